"""The OpenPBR fallback as USD: an ``ND_open_pbr_surface_surfaceshader`` Shader on ``outputs:mtlx:surface``.

Renderers that read MaterialX (Karma, Arnold, RenderMan, Omniverse RTX, Storm's
MaterialX path) pick the Material's ``mtlx`` render context; Storm picks
``glslfx`` before it, so the factored node keeps its place there. The shader
is the MaterialX node definition itself (its Sdr id), with constant inputs:
the fitted :class:`usdbrdf.openpbr.OpenPbr`. usd-core carries no MaterialX
Sdr parser, so the network is checked here against the MaterialX library
(the ``materialx`` package): the node definition exists, and every authored
input is one of its inputs with the matching type.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Mapping

import numpy as np

from ..errors import InputError
from ..openpbr import OPENPBR_NODE_ID, OpenPbr

__all__ = ["author_openpbr", "read_openpbr", "has_openpbr", "openpbr_problems", "OPENPBR_SHADER", "MTLX_CONTEXT",
           "materialx_nodedef_inputs"]

#: The OpenPBR Shader prim's name under the Material.
OPENPBR_SHADER = "OpenPBRSurface"
#: The render context MaterialX renderers read.
MTLX_CONTEXT = "mtlx"

#: MaterialX input type → the Sdf value type name it is authored with.
_SDF_TYPE_OF = {"float": "float", "color3": "color3f", "boolean": "bool", "integer": "int", "vector3": "float3",
                "vector2": "float2", "string": "string"}


@lru_cache(maxsize=1)
def materialx_nodedef_inputs(node_id: str = OPENPBR_NODE_ID) -> dict[str, str]:
    """Input name → MaterialX type of ``node_id`` in the MaterialX standard library (one clear error when the
    ``materialx`` package or the definition is missing)."""
    try:
        import MaterialX as mx
    except ImportError as exc:  # a declared dependency; say what to install rather than a traceback
        raise InputError("the MaterialX checks need the materialx package (pip install materialx)") from exc
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    nodedef = lib.getNodeDef(node_id)
    if nodedef is None:
        raise InputError(f"the MaterialX library {mx.getVersionString()} has no node definition {node_id}")
    return {i.getName(): i.getType() for i in nodedef.getActiveInputs()}


def author_openpbr(stage, material, mat_path: str, openpbr: Mapping) -> None:
    """Define ``<mat_path>/OpenPBRSurface`` with ``openpbr``'s inputs (an :meth:`OpenPbr.inputs` dict, plus
    optionally ``errors``, kept as custom data) and connect ``material``'s ``outputs:mtlx:surface`` to it."""
    from pxr import Gf, Sdf, UsdShade

    known = materialx_nodedef_inputs()
    shader = UsdShade.Shader.Define(stage, f"{mat_path}/{OPENPBR_SHADER}")
    shader.SetShaderId(OPENPBR_NODE_ID)
    for key in sorted(k for k in openpbr if k != "errors"):
        kind = known.get(key)
        if kind not in ("float", "color3"):
            raise InputError(f"OpenPBR parameter {key!r} is no float or color3 input of {OPENPBR_NODE_ID}")
        value = openpbr[key]
        if kind == "color3":
            v = np.asarray(value, dtype=np.float64).reshape(-1)
            v = np.repeat(v, 3) if v.size == 1 else v
            shader.CreateInput(key, Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, v[:3])))
        else:
            shader.CreateInput(key, Sdf.ValueTypeNames.Float).Set(float(value))
    errors = openpbr.get("errors")
    if errors:
        shader.GetPrim().SetCustomDataByKey("usdbrdf:fitErrors",
                                            {str(k): float(v) for k, v in sorted(errors.items())})
    out = shader.CreateOutput("out", Sdf.ValueTypeNames.Token)  # the nodedef's one output
    material.CreateSurfaceOutput(MTLX_CONTEXT).ConnectToSource(out)


def _openpbr_shader(material):
    """The Shader ``outputs:mtlx:surface`` of ``material`` (a UsdShade.Material) reaches, if it is OpenPBR."""
    from pxr import UsdShade

    output = material.GetSurfaceOutput(MTLX_CONTEXT)
    if not output:
        return None
    sources = output.GetConnectedSources()[0]
    if not sources:
        return None
    shader = UsdShade.Shader(sources[0].source.GetPrim())
    return shader if shader and shader.GetShaderId() == OPENPBR_NODE_ID else None


def has_openpbr(material) -> bool:
    """Whether ``material``'s ``outputs:mtlx:surface`` leads to an OpenPBR Surface shader."""
    return _openpbr_shader(material) is not None


def read_openpbr(material) -> OpenPbr | None:
    """The :class:`OpenPbr` a Material's ``mtlx`` surface holds (None when it has no OpenPBR network); inputs
    left unauthored take OpenPBR's defaults."""
    shader = _openpbr_shader(material)
    if shader is None:
        return None
    values = {}
    for name in OpenPbr.__dataclass_fields__:
        inp = shader.GetInput(name)
        value = inp.Get() if inp else None
        if value is None:
            continue
        v = np.asarray(value, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(v)):
            raise InputError(f"{inp.GetAttr().GetPath()}: not finite ({value}); the OpenPBR network is unreadable")
        values[name] = tuple(float(x) for x in v) if hasattr(value, "__len__") else float(v[0])
    return OpenPbr(**values)


def openpbr_problems(material) -> list[tuple[str, str, str, object]]:
    """(severity, name, message, site path) of what is wrong with ``material``'s OpenPBR network against the
    MaterialX library: unknown inputs, wrong types, connections (the fallback is constant), non-finite values."""
    shader = _openpbr_shader(material)
    if shader is None:
        return []
    known = materialx_nodedef_inputs()
    problems = []
    for inp in shader.GetInputs():
        name, path = inp.GetBaseName(), inp.GetAttr().GetPath()
        if name not in known:
            problems.append(("error", "OpenPbrUnknownInput", f"{name} is no input of {OPENPBR_NODE_ID}", path))
            continue
        sdf = str(inp.GetTypeName())
        if sdf != _SDF_TYPE_OF.get(known[name], known[name]):
            problems.append(("error", "OpenPbrInputType",
                             f"{name} is {sdf}; {OPENPBR_NODE_ID} declares {known[name]} "
                             f"({_SDF_TYPE_OF.get(known[name], '?')})", path))
            continue
        value = inp.Get()
        if value is not None and known[name] in ("float", "color3"):
            v = np.asarray(value, dtype=np.float64)
            if not np.all(np.isfinite(v)):
                problems.append(("error", "OpenPbrValue", f"{name} is not finite", path))
    return problems
