"""Write the small scenes of tests/test_storm.py's per-mechanism checks (run from the repository root):

    .venv/bin/python tests/data/scenes/make_scenes.py

Each scene is one mechanism a production scene uses, on a camera and two distant lights: ``subsets.usda``
(a materialBind GeomSubset), ``instances.usda`` (instanceable references of ``proto.usda``), ``instancer.usda``
(a PointInstancer), ``purpose.usda`` (preview- and full-purpose bindings), ``subdivision.usda`` (a
Catmull–Clark mesh without normals), ``double_sided.usda`` (an open surface seen from its front) and
``double_sided_back.usda`` / ``single_sided_back.usda`` (seen from behind: shaded with the normal turned, or
unlit, as Storm draws them), ``textured.usda`` and ``textured_srgb.usda`` (a UsdPreviewSurface whose
diffuseColor is a UsdUVTexture read at ``primvars:st``: a linear EXR with repeat / useMetadata (Storm: clamp)
wrap, scale and bias on a cube, its green and blue the roughness and metallic; an 8-bit sRGB PNG with clamp / black wrap on a quad; both written here, 16 × 16 texels, into ``textures/``).
Every scene binds the factored material of ``lambert/`` (a Lambertian written by usdbrdf; its measurement is
``lambert.npz``) beside plain UsdPreviewSurface materials of distinct colours, so a wrong binding shows.
Written by the usdbrdf authors for these tests; no third-party data.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ALBEDO = (0.7, 0.55, 0.35)
COLOURS = {"Red": (0.8, 0.1, 0.1), "Blue": (0.1, 0.2, 0.8), "Green": (0.1, 0.7, 0.2)}


def _header() -> str:
    return '#usda 1.0\n(\n    defaultPrim = "World"\n    upAxis = "Y"\n    metersPerUnit = 1\n)\n'


def _world(body: str, eye=(0.0, 1.0, 7.0)) -> str:
    looks = "".join(
        f'''    def Material "{name}" {{
        token outputs:surface.connect = </World/Looks/{name}/S.outputs:surface>
        def Shader "S" {{
            uniform token info:id = "UsdPreviewSurface"
            color3f inputs:diffuseColor = {rgb}
            float inputs:roughness = 0.6
            token outputs:surface
        }}
    }}
''' for name, rgb in COLOURS.items())
    return _header() + f'''def Xform "World" {{
    def Scope "Looks" {{
{looks}        def "Measured" (prepend references = @./lambert/lambert.usda@</lambert/Looks/lambert>) {{}}
    }}
    def Camera "Camera" {{
        float focalLength = 35
        float horizontalAperture = 20.955
        float verticalAperture = 20.955
        float2 clippingRange = (0.1, 100)
        double3 xformOp:translate = {eye}
        float3 xformOp:rotateXYZ = (-8, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateXYZ"]
    }}
    def DistantLight "Key" {{
        float inputs:intensity = 2.5
        bool inputs:normalize = 1
        float3 xformOp:rotateXYZ = (-35, 30, 0)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    }}
    def DistantLight "Fill" {{
        float inputs:intensity = 0.8
        bool inputs:normalize = 1
        float3 xformOp:rotateXYZ = (-10, -60, 0)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    }}
{body}}}
'''


def _cube(name: str, binding: str, at=(0.0, 0.0, 0.0), scheme: str = "none", extra: str = "", size: float = 1.0) -> str:
    s = size
    pts = [(-s, -s, s), (s, -s, s), (-s, s, s), (s, s, s), (-s, s, -s), (s, s, -s), (-s, -s, -s), (s, -s, -s)]
    points = ", ".join(f"({x:g}, {y:g}, {z:g})" for x, y, z in pts)
    return f'''    def Mesh "{name}" (prepend apiSchemas = ["MaterialBindingAPI"]) {{
        int[] faceVertexCounts = [4, 4, 4, 4, 4, 4]
        int[] faceVertexIndices = [0, 1, 3, 2, 2, 3, 5, 4, 4, 5, 7, 6, 6, 7, 1, 0, 1, 7, 5, 3, 6, 0, 2, 4]
        point3f[] points = [{points}]
        uniform token subdivisionScheme = "{scheme}"
        rel material:binding = <{binding}>
        double3 xformOp:translate = {at}
        float3 xformOp:rotateXYZ = (25, 35, 0)
        uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateXYZ"]
{extra}    }}
'''


def _sheet(binding: str, double_sided: bool, turned: bool) -> str:
    """An open, folded sheet facing the camera (its front, concave side) or, ``turned``, showing its back."""
    return f'''    def Mesh "Sheet" (prepend apiSchemas = ["MaterialBindingAPI"]) {{
        int[] faceVertexCounts = [4, 4, 4]
        int[] faceVertexIndices = [0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6]
        point3f[] points = [(-2, -1, 0.8), (-0.7, -1, -0.4), (0.7, -1, -0.4), (2, -1, 0.8),
                            (-2, 1, 0.8), (-0.7, 1, -0.4), (0.7, 1, -0.4), (2, 1, 0.8)]
        uniform bool doubleSided = {int(double_sided)}
        rel material:binding = <{binding}>
        float3 xformOp:rotateXYZ = (0, {180 if turned else 0}, 0)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    }}
'''


#: The textured scene's two UsdPreviewSurface materials: (name, file, wrapS, wrapT, scale, bias).
TEXTURED = (("Tiles", "textures/tiles.exr", "repeat", "useMetadata", (0.9, 0.9, 0.9, 1.0), (0.05, 0.05, 0.05, 0.0)),
            ("Label", "textures/label.png", "clamp", "black", (1.0, 1.0, 1.0, 1.0), (0.0, 0.0, 0.0, 0.0)))


def _textured_looks(which: str) -> str:
    out = ""
    for name, file, wrap_s, wrap_t, scale, bias in (t for t in TEXTURED if t[0] == which):
        # the tiles' roughness and metallic come from the same texture's green and blue: the workflow per pixel
        scalars = (f"            float inputs:roughness.connect = </World/TexLooks/{name}/Tex.outputs:g>\n"
                   f"            float inputs:metallic.connect = </World/TexLooks/{name}/Tex.outputs:b>\n"
                   if name == "Tiles" else "            float inputs:roughness = 0.6\n")
        out += f'''    def Material "{name}" {{
        token outputs:surface.connect = </World/TexLooks/{name}/S.outputs:surface>
        def Shader "S" {{
            uniform token info:id = "UsdPreviewSurface"
            color3f inputs:diffuseColor.connect = </World/TexLooks/{name}/Tex.outputs:rgb>
{scalars}            token outputs:surface
        }}
        def Shader "Tex" {{
            uniform token info:id = "UsdUVTexture"
            asset inputs:file = @./{file}@
            float2 inputs:st.connect = </World/TexLooks/{name}/Uv.outputs:result>
            token inputs:wrapS = "{wrap_s}"
            token inputs:wrapT = "{wrap_t}"
            float4 inputs:scale = {scale}
            float4 inputs:bias = {bias}
            float3 outputs:rgb
            float outputs:g
            float outputs:b
        }}
        def Shader "Uv" {{
            uniform token info:id = "UsdPrimvarReader_float2"
            string inputs:varname = "st"
            float2 outputs:result
        }}
    }}
'''
    return '    def Scope "TexLooks" {\n' + out + "    }\n"


def _textured(which: str) -> str:
    """A measured sphere beside a textured cube (``Tiles``: st beyond [0, 1] on every face, so the wraps show)
    or quad (``Label``)."""
    st = ", ".join(["(-0.5, -0.5), (1.5, -0.5), (1.5, 1.5), (-0.5, 1.5)"] * 6)
    cube = _cube("Tiles", "/World/TexLooks/Tiles", at=(0.0, 0.0, 0.0), size=0.7, extra=f'''        texCoord2f[] primvars:st = [{st}] (
            interpolation = "faceVarying"
        )
''')
    quad = '''    def Mesh "Quad" (prepend apiSchemas = ["MaterialBindingAPI"]) {
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-0.8, -0.8, 0), (0.8, -0.8, 0), (0.8, 0.8, 0), (-0.8, 0.8, 0)]
        texCoord2f[] primvars:st = [(-0.25, -0.25), (1.25, -0.25), (1.25, 1.25), (-0.25, 1.25)] (
            interpolation = "vertex"
        )
        normal3f[] normals = [(0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1)] (interpolation = "vertex")
        uniform token subdivisionScheme = "none"
        rel material:binding = </World/TexLooks/Label>
        double3 xformOp:translate = (2.1, 0, 0)
        float3 xformOp:rotateXYZ = (0, -20, 0)
        uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateXYZ"]
    }
'''
    ball = '''    def Sphere "Ball" (prepend apiSchemas = ["MaterialBindingAPI"]) {
        double radius = 0.8
        rel material:binding = </World/Looks/Measured>
        double3 xformOp:translate = (-2.1, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
'''
    return _world(_textured_looks(which) + ball + (cube if which == "Tiles" else quad), eye=(0.0, 1.0, 10.0))


def write_textures() -> None:
    """``textures/tiles.exr`` (linear, half) and ``textures/label.png`` (8-bit sRGB): 16 × 16 texels of smooth
    colour waves, each texel distinct (the first row of the file is the image's top, t = 1)."""
    import OpenImageIO as oiio

    (HERE / "textures").mkdir(exist_ok=True)
    j, i = np.mgrid[0:16, 0:16] / 15.0
    tiles = np.stack([0.45 + 0.3 * np.sin(2.0 * np.pi * i), 0.15 + 0.6 * j, 0.45 + 0.3 * np.cos(np.pi * (i + j))], -1)
    label = np.stack([40 + 180 * i, 230 - 160 * j, 120 + 100 * np.sin(np.pi * (2 * i - j))], axis=-1)
    for name, pixels, fmt in (("tiles.exr", tiles.astype(np.float32), "half"),
                              ("label.png", np.rint(label).astype(np.uint8), "uint8")):
        out = oiio.ImageOutput.create(str(HERE / "textures" / name))
        out.open(str(HERE / "textures" / name), oiio.ImageSpec(16, 16, 3, fmt))
        out.write_image(pixels)
        out.close()


def scenes() -> dict[str, str]:
    measured = "/World/Looks/Measured"
    subset = '''        def GeomSubset "Top" (prepend apiSchemas = ["MaterialBindingAPI"]) {
            uniform token elementType = "face"
            uniform token familyName = "materialBind"
            int[] indices = [1, 4]
            rel material:binding = </World/Looks/Blue>
        }
'''
    out = {
        "subsets.usda": _world(_cube("Box", measured, extra=subset, size=1.2)),
        "instances.usda": _world("".join(
            f'''    def Xform "Piece{k}" (
        prepend references = @./proto.usda@
        instanceable = true
        prepend apiSchemas = ["MaterialBindingAPI"]
    ) {{
        rel material:binding = <{binding}>
        double3 xformOp:translate = ({x}, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
''' for k, (x, binding) in enumerate(((-1.6, measured), (0.0, "/World/Looks/Red"), (1.6, measured))))),
        "instancer.usda": _world(f'''    def PointInstancer "Pawns" (prepend apiSchemas = ["MaterialBindingAPI"]) {{
        point3f[] positions = [(-1.8, -0.5, 0), (0, 0.5, 0), (1.8, -0.5, 0)]
        int[] protoIndices = [0, 1, 0]
        rel prototypes = [</World/Pawns/Protos/Ball>, </World/Pawns/Protos/Box>]
        rel material:binding = <{measured}>
        def Scope "Protos" {{
            def Sphere "Ball" {{
                double radius = 0.7
            }}
            def Cube "Box" (prepend apiSchemas = ["MaterialBindingAPI"]) {{
                double size = 1.1
                rel material:binding = </World/Looks/Green>
            }}
        }}
    }}
'''),
        "purpose.usda": _world(f'''    def Sphere "Preview" (prepend apiSchemas = ["MaterialBindingAPI"]) {{
        double radius = 1
        rel material:binding:preview = <{measured}>
        rel material:binding = </World/Looks/Red>
        double3 xformOp:translate = (-1.3, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
    def Sphere "Full" (prepend apiSchemas = ["MaterialBindingAPI"]) {{
        double radius = 1
        rel material:binding = <{measured}>
        rel material:binding:full = </World/Looks/Blue>
        double3 xformOp:translate = (1.3, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
'''),
        "subdivision.usda": _world(_cube("Cage", measured, scheme="catmullClark", size=1.2)),
        "double_sided.usda": _world(_sheet(measured, double_sided=True, turned=False)),
        "double_sided_back.usda": _world(_sheet(measured, double_sided=True, turned=True)),
        "single_sided_back.usda": _world(_sheet(measured, double_sided=False, turned=True)),
        "textured.usda": _textured("Tiles"),
        "textured_srgb.usda": _textured("Label"),
        "proto.usda": _header().replace('defaultPrim = "World"', 'defaultPrim = "Proto"')
        + 'def Xform "Proto" {\n    def Sphere "Ball" {\n        double radius = 0.7\n    }\n}\n',
    }
    return out


def write_lambert() -> None:
    """``lambert/``: a factored Lambertian asset (pgp at 4², albedo :data:`ALBEDO`) and its measurement."""
    sys.path.insert(0, str(HERE.parents[2]))
    import usdbrdf.usd as uu
    from usdbrdf.factor import Factorization, get_layout
    from usdbrdf.geometry import uniform_hemisphere

    r = 4
    fac = Factorization(get_layout("pgp", r), {"p": np.ones((r, r, 3)), "g": np.ones((r, r, 3))},
                        np.asarray(ALBEDO) / np.pi)
    wi, wo = uniform_hemisphere(600, 1), uniform_hemisphere(600, 2)
    np.savez(HERE / "lambert.npz", wi=wi, wo=wo, f=fac.evaluate(wi, wo))
    preview = {"diffuseColor": ALBEDO, "specularColor": (0.0, 0.0, 0.0), "useSpecularWorkflow": 1,
               "roughness": 1.0, "metallic": 0.0}
    uu.write_material_asset(fac, HERE / "lambert", "lambert", preview=preview, source_path=HERE / "lambert.npz")


def main() -> int:
    write_lambert()
    write_textures()
    for name, text in scenes().items():
        (HERE / name).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
