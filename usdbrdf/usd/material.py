"""Write a factorization as a USD material asset, and read one back.

An asset is a folder (written whole or not at all, :func:`usdbrdf.atomic.atomic_dir`)::

    <out_dir>/
      <name>.usda                     the layer (or .usdc)
      textures/<name>_<tex>_r<R>.exr  one EXR per factor texture and level of detail

and the layer holds (DESIGN.md §6)::

    /<name>                    Xform, kind = component, defaultPrim
      [variantSet "resolution" = r<R> …, only with several levels of detail]
      Looks/                   Scope
        <name>                 Material + UsdBrdfFactoredMaterialAPI
          inputs:file_<tex>    asset, relative path of the texture (variants override it)
          inputs:scale, inputs:add<a>Scale   colour scales of the node (variants override them)
          outputs:surface          → PreviewSurface (UsdPreviewSurface, universal fallback)
          outputs:mtlx:surface     → OpenPBRSurface (ND_open_pbr_surface_surfaceshader, MaterialX renderers)
          outputs:glslfx:surface   → FactoredSurfaceStorm (Storm, the glslfx inline)
          outputs:usdbrdf:surface  → FactoredSurface (UsdBrdfFactoredSurface, our render context)
          Tex_<tex>            UsdUVTexture: file ← inputs:file_<tex>, raw, clamp, fallback 1
          FactoredSurface      tex<k> ← Tex_<…>.outputs:rgb, terms, projections, scale
          FactoredSurfaceStorm the same inputs; info:glslfx:sourceCode = factored_brdf.glslfx, so
                               any Storm renders it with no plugin (a package too: no extra file)
          PreviewSurface       the fitted preview parameters
          OpenPBRSurface       the fitted OpenPBR Surface parameters (:mod:`usdbrdf.usd.mtlx`)

``convert --fallbacks`` leaves out either fallback (its shader and its output).

Half-float range: each texture T is written as T / s with s its per-channel
:meth:`usdbrdf.factor.Factorization.storage_scale` (:func:`usdbrdf.textures.half_range_scale`;
1 for the residual table's ratio, whose range half float holds as it is); a texture used by m product terms
multiplies the product by s^m, so the material's scale is
``scale · Π_tex s_tex^m_tex`` and an additive term's scale is
``additive_scale · s_tex``. The stored textures with the stored scales are
therefore exactly the factorization (up to half-float rounding of the texels).
Single-channel factorizations are written as grey RGB textures, because the
node's texture inputs are colours.

Output is deterministic: the same factorization gives byte-identical files.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..atomic import atomic_dir, atomic_path, mark_file
from ..errors import InputError
from ..settings import USD_FORMATS
from ..textures import DOME_TABLE_FORMAT, read_factor_texture, scale_problem, write_factor_texture
from . import _plugin
from .mtlx import author_openpbr
from .shader import (
    DOME_TABLE_INPUT,
    MAX_ADDITIVE,
    MAX_TERMS,
    MAX_TEXTURES,
    PROJECTION_CODES,
    RENDER_CONTEXT,
    projection_code,
    storm_glslfx,
    texture_slots,
)

__all__ = [
    "write_material_asset",
    "read_material_asset",
    "open_stage",
    "write_usdz",
    "find_factored_materials",
    "texture_file_name",
    "dome_table_file_name",
    "read_dome_table",
    "VARIANT_SET",
]

#: Name of the variant set that switches levels of detail.
VARIANT_SET = "resolution"
_FILE_FORMATS = {f: f".{f}" for f in USD_FORMATS}
_TEXTURE_FORMAT = "usdbrdf.factor-texture"
#: Largest dome-table value written (the table is float EXR).
FLOAT32_MAX = float(np.finfo(np.float32).max)


def texture_file_name(name: str, texture: str, resolution: int) -> str:
    """File name of one factor texture of asset ``name`` (in the asset's ``textures/`` folder)."""
    return f"{name}_{texture}_r{resolution}.exr"


# --- preparation ---------------------------------------------------------------------------


@dataclass
class _Lod:
    """One level of detail as written: variant name, stored textures and folded scales."""

    variant: str
    resolution: int
    files: dict  # texture name -> relative path
    stored: dict  # texture name -> (R, R, 3) texels as written
    texture_scale: dict  # texture name -> (C,) half-range divisor
    scale: np.ndarray  # (C,) product scale including the folded divisors
    additive_scale: dict  # texture name -> (C,)


#: Longest asset or texture name: texture files are named after both, and file names stop at 255 bytes.
MAX_NAME_LENGTH = 96


def check_identifier(kind: str, value: str) -> None:
    """Refuse (``InputError``) a name that is not a USD identifier or longer than :data:`MAX_NAME_LENGTH`."""
    from pxr import Tf

    if not isinstance(value, str) or not Tf.IsValidIdentifier(value):
        raise InputError(f"{kind} {value!r} is not a valid USD identifier (letters, digits, underscore)")
    if len(value) > MAX_NAME_LENGTH:
        raise InputError(f"{kind} is {len(value)} characters long; at most {MAX_NAME_LENGTH} (file names are "
                         "made from it)")


def _check_layout(fac) -> None:
    layout = fac.layout
    if len(layout.textures) > MAX_TEXTURES:
        raise InputError(f"layout {layout.name!r} has {len(layout.textures)} textures; the node takes at most {MAX_TEXTURES}")
    if len(layout.terms) > MAX_TERMS:
        raise InputError(f"layout {layout.name!r} has {len(layout.terms)} product terms; the node takes at most {MAX_TERMS}")
    if len(layout.additive) > MAX_ADDITIVE:
        raise InputError(f"layout {layout.name!r} has {len(layout.additive)} additive terms; the node takes at most {MAX_ADDITIVE}")
    for term in layout.terms + layout.additive:
        projection_code(term.projection)
    for spec in layout.textures:
        check_identifier("texture name", spec.name)
    if fac.num_channels not in (1, 3):
        raise InputError(f"factorization has {fac.num_channels} channels; a material needs 1 or 3")


def _same_structure(a, b) -> bool:
    la, lb = a.layout, b.layout
    return (
        la.name == lb.name
        and [t.name for t in la.textures] == [t.name for t in lb.textures]
        and la.terms == lb.terms
        and la.additive == lb.additive
        and a.channels == b.channels
    )


def _resampled(fac, resolution: int | np.integer):
    """``fac`` with every texture resampled to resolution × resolution (GPU lookups at the new texel centres)."""
    from ..factor import Factorization
    from ..geometry import bilinear_lookup, texel_centers

    if not isinstance(resolution, (int, np.integer)) or isinstance(resolution, bool) or resolution < 2:
        raise InputError(f"level of detail must be a Factorization or an integer resolution >= 2, got {resolution!r}")
    st = texel_centers(int(resolution))
    fixed = {t.name for t in fac.layout.textures if t.fixed}  # e.g. the 8×8 diffuse body keeps its size
    textures = {k: (v if k in fixed else np.asarray(bilinear_lookup(v, st))) for k, v in fac.textures.items()}
    return Factorization(
        layout=fac.layout.with_resolution(int(resolution)),
        textures=textures,
        scale=fac.scale,
        channels=fac.channels,
        color_space=fac.color_space,
        additive_scale=fac.additive_scale,
        settings=fac.settings,
        diagnostics=fac.diagnostics,
        source_sha256=fac.source_sha256,
    )


def _prepare_lod(fac, name: str) -> _Lod:
    layout = fac.layout
    resolution = layout.resolution
    scale = fac.scale.copy()
    additive = {}
    stored, tscale, files = {}, {}, {}
    additive_names = {t.name for t in layout.additive_textures}
    for spec in layout.textures:
        tex = fac.textures[spec.name]
        s = fac.storage_scale(spec.name)
        stored_tex = tex / s
        if fac.num_channels == 1:
            stored_tex = np.repeat(stored_tex, 3, axis=-1)
        stored[spec.name] = stored_tex
        tscale[spec.name] = s
        files[spec.name] = f"./textures/{texture_file_name(name, spec.name, spec.resolution)}"
        if spec.name in additive_names:
            base = fac.additive_scale.get(spec.name, np.ones(fac.num_channels))
            additive[spec.name] = np.asarray(base, dtype=np.float64) * s
        else:
            scale = scale * s ** layout.multiplicity(spec.name)
    for what, values in [("scale", scale)] + [(f"additive scale of {k!r}", v) for k, v in additive.items()]:
        problem = scale_problem(values)
        if problem:
            raise InputError(f"{name}: the {what} {problem}; the asset is not written")
    return _Lod(f"r{resolution}", resolution, files, stored, tscale, scale, additive)


def _source_identity(source_path, fac, out_dir: Path) -> tuple[str, str]:
    """(path as recorded, sha256) of the measurement: the path relative to the asset folder ``out_dir`` with
    forward slashes, so that the folder moves with its measurement and records no path of this machine."""
    from ..samples import file_sha256

    if source_path is None:
        return "", fac.source_sha256 or ""
    path = Path(source_path)
    try:
        recorded = Path(os.path.relpath(path.absolute(), Path(out_dir).absolute())).as_posix()
    except ValueError:  # another drive: no relative path exists
        recorded = path.name
    if path.is_file():
        return recorded, file_sha256(path)
    if fac.source_sha256:
        return recorded, fac.source_sha256
    raise InputError(f"{source_path}: source measurement not found (needed for its sha256)")


def _rgb(values) -> tuple[float, float, float]:
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, 3)
    return float(v[0]), float(v[1]), float(v[2])


# --- authoring -----------------------------------------------------------------------------


def _author_preview(shader, preview: Mapping) -> None:
    """Set UsdPreviewSurface inputs from ``preview`` (names and types from its Sdr definition)."""
    from pxr import Gf, Sdr, Vt

    node = Sdr.Registry().GetShaderNodeByIdentifier("UsdPreviewSurface")
    params = {k: v for k, v in preview.items() if k != "errors"}
    if "specularColor" in params and "useSpecularWorkflow" not in params:
        params["useSpecularWorkflow"] = 1
    for key in sorted(params):
        prop = node.GetShaderInput(key) if node else None
        if prop is None:
            raise InputError(f"preview parameter {key!r} is no UsdPreviewSurface input")
        sdf_type = prop.GetTypeAsSdfType().GetSdfType()
        value = params[key]
        if sdf_type.type == Gf.Vec3f:
            value = Gf.Vec3f(*_rgb(value))
        elif sdf_type.type.typeName == "float":
            value = float(value)
        elif sdf_type.type.typeName == "int":
            value = int(value)
        shader.CreateInput(key, sdf_type).Set(value)
    errors = preview.get("errors")
    if errors:
        shader.GetPrim().SetCustomDataByKey(
            "usdbrdf:fitErrors", {str(k): float(v) for k, v in sorted(errors.items())}
        )


def _set_lod_values(material, prim, lod: _Lod, texture_names, additive_terms, channels: int) -> None:
    """Author what differs between levels of detail (in the current edit target)."""
    from pxr import Gf, Sdf, Vt

    for tex in texture_names:
        material.CreateInput(f"file_{tex}", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(lod.files[tex]))
    material.CreateInput("scale", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*_rgb(lod.scale)))
    for a, term in enumerate(additive_terms):
        material.CreateInput(f"add{a}Scale", Sdf.ValueTypeNames.Color3f).Set(
            Gf.Vec3f(*_rgb(lod.additive_scale[term.texture]))
        )
    prim.GetAttribute("usdbrdf:scale").Set(Vt.FloatArray([float(x) for x in lod.scale[:channels]]))
    prim.GetAttribute("usdbrdf:resolution").Set(int(lod.resolution))


def dome_table_file_name(name: str) -> str:
    """File name of the dome table of asset ``name`` (in ``textures/``; one for every level of detail)."""
    return f"{name}_dome.exr"


def _author_layer(path: Path, name: str, fac, lods: list[_Lod], preview, source, color_space, errors, up_axis,
                  openpbr=None, with_preview: bool = True):
    from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, Vt

    layout = fac.layout
    texture_names = texture_slots(layout)
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, f"/{name}").GetPrim())
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
    UsdGeom.SetStageUpAxis(stage, up_axis)
    root = stage.GetDefaultPrim()
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    UsdGeom.Scope.Define(stage, f"/{name}/Looks")
    mat_path = f"/{name}/Looks/{name}"
    material = UsdShade.Material.Define(stage, mat_path)
    prim = material.GetPrim()
    prim.ApplyAPI(_plugin.SCHEMA_NAME)
    prim.GetAttribute("usdbrdf:layout").Set(layout.name)
    prim.GetAttribute("usdbrdf:textureNames").Set(Vt.TokenArray(texture_names))
    prim.GetAttribute("usdbrdf:scaleColorSpace").Set(color_space)
    prim.GetAttribute("usdbrdf:source:path").Set(source[0])
    prim.GetAttribute("usdbrdf:source:sha256").Set(source[1])
    for key, attr in (("log_rmse", "logRmse"), ("cos_nrmse", "cosNrmse"), ("rel_rmse", "relRmse")):
        if errors and key in errors and errors[key] is not None and np.isfinite(errors[key]):
            prim.GetAttribute(f"usdbrdf:fit:{attr}").Set(float(errors[key]))

    # Interface inputs first (declared on the Material itself, values per LOD below).
    file_inputs = {t: material.CreateInput(f"file_{t}", Sdf.ValueTypeNames.Asset) for t in texture_names}
    scale_input = material.CreateInput("scale", Sdf.ValueTypeNames.Color3f)
    add_inputs = [material.CreateInput(f"add{a}Scale", Sdf.ValueTypeNames.Color3f) for a in range(len(layout.additive))]

    # Two nodes with the same inputs: FactoredSurface by its Sdr id (our render context, the validator),
    # FactoredSurfaceStorm by the glslfx source the layer carries (any Storm, no plugin or registration needed).
    node = UsdShade.Shader.Define(stage, f"{mat_path}/FactoredSurface")
    node.SetShaderId(_plugin.NODE_ID)
    storm = UsdShade.Shader.Define(stage, f"{mat_path}/FactoredSurfaceStorm")
    storm.SetSourceCode(storm_glslfx(layout), "glslfx")
    rgbs = []
    for slot, tex in enumerate(texture_names):
        uv = UsdShade.Shader.Define(stage, f"{mat_path}/Tex_{tex}")
        uv.SetShaderId("UsdUVTexture")
        uv.CreateInput("file", Sdf.ValueTypeNames.Asset).ConnectToSource(file_inputs[tex])
        uv.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
        uv.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        uv.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
        uv.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(1.0, 1.0, 1.0, 1.0))
        rgbs.append(uv.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    dome = UsdShade.Shader.Define(stage, f"{mat_path}/Tex_{DOME_TABLE_INPUT}")
    dome.SetShaderId("UsdUVTexture")
    dome.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(f"./textures/{dome_table_file_name(name)}"))
    dome.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    dome.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    dome.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    dome.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(0.0, 0.0, 0.0, 1.0))
    dome_rgb = dome.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    for shader in (node, storm):
        for slot, rgb in enumerate(rgbs):
            shader.CreateInput(f"tex{slot}", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
        shader.CreateInput(DOME_TABLE_INPUT, Sdf.ValueTypeNames.Color3f).ConnectToSource(dome_rgb)
        shader.CreateInput("scale", Sdf.ValueTypeNames.Color3f).ConnectToSource(scale_input)
        shader.CreateInput("termCount", Sdf.ValueTypeNames.Int).Set(len(layout.terms))
        for k, term in enumerate(layout.terms):
            shader.CreateInput(f"term{k}Texture", Sdf.ValueTypeNames.Int).Set(texture_names.index(term.texture))
            shader.CreateInput(f"term{k}Projection", Sdf.ValueTypeNames.Int).Set(projection_code(term.projection))
        shader.CreateInput("addCount", Sdf.ValueTypeNames.Int).Set(len(layout.additive))
        for a, term in enumerate(layout.additive):
            shader.CreateInput(f"add{a}Texture", Sdf.ValueTypeNames.Int).Set(texture_names.index(term.texture))
            shader.CreateInput(f"add{a}Projection", Sdf.ValueTypeNames.Int).Set(projection_code(term.projection))
            shader.CreateInput(f"add{a}Scale", Sdf.ValueTypeNames.Color3f).ConnectToSource(add_inputs[a])
    material.CreateSurfaceOutput(RENDER_CONTEXT).ConnectToSource(node.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    material.CreateSurfaceOutput("glslfx").ConnectToSource(storm.CreateOutput("surface", Sdf.ValueTypeNames.Token))

    if with_preview:
        preview_shader = UsdShade.Shader.Define(stage, f"{mat_path}/PreviewSurface")
        preview_shader.SetShaderId("UsdPreviewSurface")
        _author_preview(preview_shader, preview or {})
        material.CreateSurfaceOutput().ConnectToSource(preview_shader.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    if openpbr is not None:
        author_openpbr(stage, material, mat_path, openpbr)

    channels = fac.num_channels
    if len(lods) == 1:
        _set_lod_values(material, prim, lods[0], texture_names, layout.additive, channels)
    else:
        # Only inside the variants: a local opinion on the Material would be stronger than any variant's.
        vset = root.GetVariantSets().AddVariantSet(VARIANT_SET)
        for lod in lods:
            vset.AddVariant(lod.variant)
            vset.SetVariantSelection(lod.variant)
            with vset.GetVariantEditContext():
                _set_lod_values(material, prim, lod, texture_names, layout.additive, channels)
        vset.SetVariantSelection(lods[0].variant)
    save_layer(stage.GetRootLayer())


def write_material_asset(
    factorization,
    out_dir: str | Path,
    name: str,
    preview: Mapping | None = None,
    source_path: str | Path | None = None,
    lods: Sequence | None = None,
    color_space: str | None = None,
    file_format: str = "usda",
    errors: Mapping | None = None,
    up_axis: str = "Y",
    dome_table: np.ndarray | None = None,
    openpbr: Mapping | None = None,
    with_preview: bool = True,
) -> dict:
    """Write ``factorization`` as a material asset folder ``out_dir`` (replaced whole, atomically).

    Args:
        factorization: a :class:`usdbrdf.factor.Factorization` (1 or 3 channels).
        out_dir: the asset folder; an existing one is replaced only on success.
        name: asset, root prim and Material name (a USD identifier).
        preview: UsdPreviewSurface inputs (``diffuseColor``, ``specularColor`` or
            ``metallic``, ``roughness``, ``ior``, …) plus optionally ``errors``
            (the preview's own fit errors, kept as custom data).
        source_path: the measurement file; its path and sha256 go into the schema.
        lods: further levels of detail: factorizations of the same layout, or
            integer resolutions (the textures resampled as the GPU samples them).
            With any, the root gets a ``resolution`` variant set, default = the
            main factorization.
        color_space: colour space of the scales; default the factorization's.
        file_format: ``"usda"`` or ``"usdc"``.
        errors: fit errors (``log_rmse``, ``cos_nrmse``, ``rel_rmse``); default
            ``factorization.diagnostics["errors"]``.
        up_axis: stage up axis, ``"Y"`` or ``"Z"``.
        dome_table: the dome table (:func:`usdbrdf.dome.fit_dome_table`); default fitted to
            ``factorization`` here. Written as ``textures/<name>_dome.exr``, shared by every level of detail.
        openpbr: OpenPBR Surface inputs (:meth:`usdbrdf.openpbr.OpenPbr.inputs`, plus optionally ``errors``):
            written as the ``mtlx`` render context's surface (:mod:`usdbrdf.usd.mtlx`); None: none.
        with_preview: write the UsdPreviewSurface (the universal ``outputs:surface``); False leaves it out.

    Returns:
        A report: paths (layer, textures, relative to ``out_dir``), bytes,
        levels of detail, material path, scales.
    """
    _plugin.register()
    if file_format not in _FILE_FORMATS:
        raise InputError(f"file_format must be one of {sorted(_FILE_FORMATS)}, got {file_format!r}")
    if up_axis not in ("Y", "Z"):
        raise InputError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}")
    check_identifier("asset name", name)
    _check_layout(factorization)
    chain = [factorization]
    for lod in lods or ():
        if not hasattr(lod, "layout") and isinstance(lod, (int, np.integer)) and not isinstance(lod, bool) and \
                int(lod) in {f.layout.resolution for f in chain}:
            continue  # the main resolution (or a repeat) named again in the list: that level exists already
        chain.append(lod if hasattr(lod, "layout") else _resampled(factorization, lod))
    for other in chain[1:]:
        if not _same_structure(factorization, other):
            raise InputError("every level of detail must have the main factorization's layout, terms and channels")
    prepared = [_prepare_lod(f, name) for f in chain]
    variants = [p.variant for p in prepared]
    if len(set(variants)) != len(variants):
        raise InputError(f"levels of detail need distinct resolutions, got {variants}")
    source = _source_identity(source_path, factorization, Path(out_dir))
    errors = errors if errors is not None else dict(factorization.diagnostics.get("errors", {}) or {})
    color_space = color_space or factorization.color_space
    out_dir = Path(out_dir)
    layer_name = f"{name}{_FILE_FORMATS[file_format]}"
    textures, written_texels = [], {}
    if dome_table is None:
        from ..dome import fit_dome_table

        dome_table = fit_dome_table(factorization.evaluate, factorization.num_channels)
    dome_table = np.asarray(dome_table, dtype=np.float64)
    if not np.all(np.isfinite(dome_table)) or np.abs(dome_table).max(initial=0.0) > FLOAT32_MAX:
        raise InputError(f"{name}: the dome table is not finite and within ±{FLOAT32_MAX:.4g} (the factorization's "
                         "albedo overflows); the asset is not written")
    with atomic_dir(out_dir) as tmp:
        rel = f"textures/{dome_table_file_name(name)}"
        write_factor_texture(tmp / rel, dome_table, metadata={"format": DOME_TABLE_FORMAT, "asset": name,
                                                             "source_sha256": source[1]},
                             dtype="float", mipmap=False, square=False)
        textures.append(rel)
        for lod, fac in zip(prepared, chain):
            for spec in fac.layout.textures:
                meta = {
                    "format": _TEXTURE_FORMAT,
                    "asset": name,
                    "layout": fac.layout.name,
                    "texture": spec.name,
                    "channels": ",".join(fac.channels),
                    "texture_scale": [float(x) for x in lod.texture_scale[spec.name]],
                    "source_sha256": source[1],
                }
                rel = lod.files[spec.name][2:]
                if rel in written_texels:  # a fixed-size texture (the diffuse body) is shared by every LOD
                    if not np.array_equal(written_texels[rel], lod.stored[spec.name]):
                        raise InputError(f"levels of detail disagree on {rel}: a fixed-size texture must be "
                                         "the same in every level")
                    continue
                write_factor_texture(tmp / rel, lod.stored[spec.name], metadata=meta)
                written_texels[rel] = lod.stored[spec.name]
                textures.append(rel)
        _author_layer(tmp / layer_name, name, factorization, prepared, preview, source, color_space, errors, up_axis,
                      openpbr=openpbr, with_preview=with_preview)
        _refuse_invalid(tmp / layer_name, name)
    _forget_layers(out_dir / layer_name)
    main = prepared[0]
    return {
        "dir": str(out_dir),
        "layer": layer_name,
        "asset": str(out_dir / layer_name),
        "material": f"/{name}/Looks/{name}",
        "textures": sorted(textures),
        "texture_bytes": int(sum((out_dir / t).stat().st_size for t in textures)),
        "lods": variants if len(prepared) > 1 else [],
        "resolution": main.resolution,
        "scale": [float(x) for x in main.scale],
        "texture_scales": {k: [float(x) for x in v] for k, v in main.texture_scale.items()},
        "source": {"path": source[0], "sha256": source[1]},
        "color_space": color_space,
    }


def write_fallback_asset(
    out_dir: str | Path,
    name: str,
    reason: str,
    preview: Mapping | None = None,
    openpbr: Mapping | None = None,
    source_path: str | Path | None = None,
    color_space: str = "lin_rec709",
    file_format: str = "usda",
    up_axis: str = "Y",
) -> dict:
    """Write a material asset folder ``out_dir`` that keeps the fitted fallbacks only, no factored node (replaced
    whole, atomically): what ``--keep-fallback`` writes where the factorization was refused.

    The layout is :func:`write_material_asset`'s (root ``/name``, Material ``/name/Looks/name``), so a scene
    overrides it alike: ``outputs:surface`` → the UsdPreviewSurface ``preview`` (when given),
    ``outputs:mtlx:surface`` → the OpenPBR network ``openpbr`` (when given; at least one of them). The Material
    records its measurement (``usdbrdf:source:path``, ``usdbrdf:source:sha256``, as custom attributes: it is
    no factored material) and why it keeps its fallback only (``usdbrdf:fallbackOnly``,
    ``usdbrdf:fallbackReason``). Returns :func:`write_material_asset`'s summary keys (no textures, no
    resolution) and ``fallback_only``: the reason.
    """
    from pxr import Kind, Sdf, Usd, UsdGeom, UsdShade

    if file_format not in _FILE_FORMATS:
        raise InputError(f"file_format must be one of {sorted(_FILE_FORMATS)}, got {file_format!r}")
    check_identifier("asset name", name)
    if preview is None and openpbr is None:
        raise InputError(f"{name}: a fallback-only asset needs a UsdPreviewSurface or an OpenPBR network")
    out_dir = Path(out_dir)
    layer_name = f"{name}{_FILE_FORMATS[file_format]}"
    source = ("", "")
    if source_path is not None:
        from ..samples import file_sha256

        path = Path(source_path)
        try:
            recorded = Path(os.path.relpath(path.absolute(), out_dir.absolute())).as_posix()
        except ValueError:
            recorded = path.name
        source = (recorded, file_sha256(path))
    mat_path = f"/{name}/Looks/{name}"
    with atomic_dir(out_dir) as tmp:
        stage = Usd.Stage.CreateNew(str(tmp / layer_name))
        stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, f"/{name}").GetPrim())
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
        UsdGeom.SetStageUpAxis(stage, up_axis)
        Usd.ModelAPI(stage.GetDefaultPrim()).SetKind(Kind.Tokens.component)
        UsdGeom.Scope.Define(stage, f"/{name}/Looks")
        material = UsdShade.Material.Define(stage, mat_path)
        prim = material.GetPrim()
        for attr, type_name, value in (("usdbrdf:source:path", Sdf.ValueTypeNames.String, source[0]),
                                       ("usdbrdf:source:sha256", Sdf.ValueTypeNames.String, source[1]),
                                       ("usdbrdf:fallbackOnly", Sdf.ValueTypeNames.Bool, True),
                                       ("usdbrdf:fallbackReason", Sdf.ValueTypeNames.String, reason),
                                       ("usdbrdf:scaleColorSpace", Sdf.ValueTypeNames.Token, color_space)):
            prim.CreateAttribute(attr, type_name, custom=True, variability=Sdf.VariabilityUniform).Set(value)
        if preview is not None:
            shader = UsdShade.Shader.Define(stage, f"{mat_path}/PreviewSurface")
            shader.SetShaderId("UsdPreviewSurface")
            _author_preview(shader, preview)
            material.CreateSurfaceOutput().ConnectToSource(shader.CreateOutput("surface", Sdf.ValueTypeNames.Token))
        if openpbr is not None:
            author_openpbr(stage, material, mat_path, openpbr)
        save_layer(stage.GetRootLayer())
        del stage
        _refuse_invalid(tmp / layer_name, name)
    _forget_layers(out_dir / layer_name)
    return {"dir": str(out_dir), "layer": layer_name, "asset": str(out_dir / layer_name), "material": mat_path,
            "textures": [], "texture_bytes": 0, "lods": [], "resolution": None,
            "source": {"path": source[0], "sha256": source[1]}, "color_space": color_space, "fallback_only": reason}


def save_layer(layer) -> None:
    """``layer.Save()``, or one :class:`InputError` naming the file and USD's reason (a full disk, a folder gone)
    instead of USD's diagnostics and a ``pxr.Tf.ErrorException``."""
    from pxr import Tf

    from .validate import tf_reason

    try:
        saved = layer.Save()
    except Tf.ErrorException as exc:
        raise InputError(f"{layer.realPath or layer.identifier}: could not be written ({tf_reason(exc)})") from None
    if not saved:
        raise InputError(f"{layer.realPath or layer.identifier}: could not be written (is the disk full?)")


def _refuse_invalid(layer: Path, name: str) -> None:
    """Run ``usdbrdf validate``'s checks on the layer just written (still under its temporary name) and refuse,
    with its first error, an asset that they would refuse: nothing the tool writes fails its own validate."""
    from .validate import validate_asset

    # The temporary layer is not reloaded afterwards: its folder name is unique (atomic_dir), and a Reload here,
    # while USD may still be tearing down the validated stage on its own worker threads, crashed the process
    # once (a segmentation fault in Sdf.Layer.Reload during a batch on a Dask worker thread).
    report = validate_asset(layer)
    if report.errors:
        first = report.errors[0]
        more = f" (and {len(report.errors) - 1} more)" if len(report.errors) > 1 else ""
        raise InputError(f"{name}: the asset would not validate: {first.name}: {first.message}{more}; nothing was "
                         "written")


def _forget_layers(path: Path) -> None:
    """Reload a layer USD may still hold open under ``path`` (an earlier asset at the same place)."""
    from pxr import Sdf

    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        layer.Reload(force=True)


# --- reading -------------------------------------------------------------------------------


def refuse_composition_cycles(stage, path) -> None:
    """One InputError for a stage whose composition has a cycle (a sublayer, reference, payload or inherit that
    leads back to itself): USD composes such a stage partially and only warns, so every later result would be of
    a scene other than the one written. Other composition errors (an asset that does not resolve) are the scene's
    own and are left to ``validate``."""
    from pxr import Pcp

    cycles = (Pcp.ErrorType_SublayerCycle, Pcp.ErrorType_ArcCycle)
    for error in stage.GetCompositionErrors():
        if getattr(error, "errorType", None) in cycles:
            raise InputError(f"{path}: composition cycle: {' '.join(str(error).split())}")


def open_stage(path: str | Path, reload: bool = True):
    """Open a USD layer as a stage (payloads loaded), re-reading it if this process saw an older version (unless
    ``reload`` is False: a layer this process holds is then used as it is); InputError if unreadable or its
    composition has a cycle (:func:`refuse_composition_cycles`)."""
    from .validate import open_readable_stage

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if reload:
        _forget_layers(path)
    stage = open_readable_stage(path)
    refuse_composition_cycles(stage, path)
    return stage


def _open_stage(path: Path, lod: str | None):
    stage = open_stage(path)
    if lod is not None:
        root = stage.GetDefaultPrim()
        vset = root.GetVariantSets().GetVariantSet(VARIANT_SET) if root else None
        if not vset or lod not in vset.GetVariantNames():
            names = vset.GetVariantNames() if vset else []
            raise InputError(f"{path}: no level of detail {lod!r} (variants: {names})")
        stage.SetEditTarget(stage.GetSessionLayer())
        vset.SetVariantSelection(lod)
    return stage


def find_factored_materials(stage) -> list:
    """Material prims of ``stage`` that carry UsdBrdfFactoredMaterialAPI, in traversal order."""
    from pxr import UsdShade

    return [p for p in stage.Traverse() if p.IsA(UsdShade.Material) and p.HasAPI(_plugin.SCHEMA_NAME)]


def input_value(shader, name):
    """The value of a UsdShade.Shader's input ``name`` through its connections (None: unset, absent, or an
    output's, which holds no value)."""
    inp = shader.GetInput(name)
    if not inp:
        return None
    producers = inp.GetValueProducingAttributes()
    return producers[0].Get() if producers else inp.Get()


def _read_texture(resolved: str, square: bool = True):
    """Read a factor texture by resolved path, also from inside a .usdz package."""
    from pxr import Ar

    if not Ar.IsPackageRelativePath(resolved):
        return read_factor_texture(resolved, square=square)
    import tempfile
    import zipfile

    package, inner = Ar.SplitPackageRelativePathOuter(resolved)
    if Ar.IsPackageRelativePath(inner):
        raise InputError(f"{resolved}: nested packages are not supported")
    with tempfile.TemporaryDirectory() as tmp, zipfile.ZipFile(package) as z:
        target = Path(tmp) / Path(inner).name
        target.write_bytes(z.read(inner))
        return read_factor_texture(target, square=square)


def read_material_asset(path: str | Path, material: str | None = None, lod: str | None = None):
    """Rebuild the :class:`usdbrdf.factor.Factorization` stored in an asset.

    Layout name, texture order, scale, colour space and source hash come from
    UsdBrdfFactoredMaterialAPI; terms, projections and additive scales from the
    UsdBrdfFactoredSurface node; texels from the textures its slots are
    connected to. ``material`` picks a Material path when the asset has
    several; ``lod`` a variant of the ``resolution`` set.
    """
    from pxr import UsdShade

    from ..factor import Factorization, Layout, Term, TextureSpec, get_layout, get_projection

    _plugin.register()
    path = Path(path)
    stage = _open_stage(path, lod)
    prims = find_factored_materials(stage)
    if material is not None:
        prims = [p for p in prims if str(p.GetPath()) == material]
    if len(prims) != 1:
        found = [str(p.GetPath()) for p in find_factored_materials(stage)]
        raise InputError(f"{path}: expected one factored material{f' at {material}' if material else ''}, found {found}")
    prim = prims[0]
    mat = UsdShade.Material(prim)

    def attr(name):
        return prim.GetAttribute(f"usdbrdf:{name}").Get()

    names = list(attr("textureNames") or [])
    scale = np.asarray(list(attr("scale") or []), dtype=np.float64)
    channels = scale.size
    source = mat.ComputeSurfaceSource(RENDER_CONTEXT)[0]
    node = UsdShade.Shader(source.GetPrim()) if source else None
    if not node or node.GetShaderId() != _plugin.NODE_ID or not names or channels not in (1, 3):
        raise InputError(f"{path}: {prim.GetPath()} is not a complete factored material (run usdbrdf validate)")
    if problem := scale_problem(scale):
        raise InputError(f"{path}: {prim.GetPath()}: usdbrdf:scale {problem}")
    codes = {v: k for k, v in PROJECTION_CODES.items()}

    def terms(prefix, count):
        out = []
        for k in range(count):
            slot = input_value(node, f"{prefix}{k}Texture")
            code = input_value(node, f"{prefix}{k}Projection")
            if slot is None or not 0 <= slot < len(names) or code not in codes:
                raise InputError(f"{path}: {node.GetPath()}: bad {prefix}{k} texture/projection ({slot}, {code})")
            out.append(Term(names[slot], codes[code]))
        return tuple(out)

    product = terms("term", int(input_value(node, "termCount") or 0))
    additive = terms("add", int(input_value(node, "addCount") or 0))
    textures, channel_names = {}, None
    for slot, tex in enumerate(names):
        inp = node.GetInput(f"tex{slot}")
        sources = inp.GetConnectedSources()[0] if inp else []
        if not sources:
            raise InputError(f"{path}: {node.GetPath()}: tex{slot} is not connected")
        asset = input_value(UsdShade.Shader(sources[0].source.GetPrim()), "file")
        if asset is None or not asset.resolvedPath:
            raise InputError(f"{path}: texture of {tex!r} ({asset.path if asset else None}) does not resolve")
        texels, meta = _read_texture(asset.resolvedPath)
        textures[tex] = texels[..., :channels]
        channel_names = channel_names or meta.get("channels")
    additive_scale = {}
    for a, term in enumerate(additive):
        add_scale = np.asarray(input_value(node, f"add{a}Scale"), dtype=np.float64).reshape(-1)[:channels]
        if problem := scale_problem(add_scale):
            raise InputError(f"{path}: {node.GetPath()}: inputs:add{a}Scale {problem}")
        additive_scale.setdefault(term.texture, add_scale)
    # which textures keep their size at every resolution: as the registered layout of that name says, and
    # the residual table's always
    try:
        known = {t.name: t.fixed for t in get_layout(str(attr("layout"))).textures}
    except InputError:
        known = {}
    fixed = {t for t in names if known.get(t)} | {a.texture for a in additive
                                                   if get_projection(a.projection).is_table}
    layout = Layout(
        name=str(attr("layout")),
        textures=tuple(TextureSpec(t, int(textures[t].shape[0]), fixed=t in fixed) for t in names),
        terms=product,
        additive=additive,
    )
    errors = {}
    for key, name in (("log_rmse", "logRmse"), ("cos_nrmse", "cosNrmse"), ("rel_rmse", "relRmse")):
        value = prim.GetAttribute(f"usdbrdf:fit:{name}").Get()
        if value is not None:
            errors[key] = float(value)
    default_channels = ("R", "G", "B") if channels == 3 else ("Y",)
    chans = tuple(channel_names.split(",")) if channel_names else default_channels
    if len(chans) != channels:
        chans = default_channels
    return Factorization(
        layout=layout,
        textures=textures,
        scale=scale,
        channels=chans,
        color_space=str(attr("scaleColorSpace")),
        additive_scale=additive_scale,
        diagnostics={"errors": errors} if errors else {},
        source_sha256=str(attr("source:sha256")) or None,
    )


def read_dome_table(path: str | Path, material: str | None = None) -> np.ndarray | None:
    """The dome table of a factored material (:mod:`usdbrdf.dome`), (rows, bins, 3); None for an asset
    written before assets carried one (its ``domeTable`` input unconnected)."""
    from pxr import UsdShade

    from ..dome import DOME_TABLE_MAX_LOBES, dome_table_lobes

    _plugin.register()
    path = Path(path)
    stage = _open_stage(path, None)
    prims = [p for p in find_factored_materials(stage) if material is None or str(p.GetPath()) == material]
    if len(prims) != 1:
        raise InputError(f"{path}: expected one factored material{f' at {material}' if material else ''}")
    source = UsdShade.Material(prims[0]).ComputeSurfaceSource(RENDER_CONTEXT)[0]
    node = UsdShade.Shader(source.GetPrim()) if source else None
    inp = node.GetInput(DOME_TABLE_INPUT) if node else None
    sources = inp.GetConnectedSources()[0] if inp else []
    if not sources:
        return None
    asset = input_value(UsdShade.Shader(sources[0].source.GetPrim()), "file")
    if asset is None or not asset.resolvedPath:
        raise InputError(f"{path}: the dome table ({asset.path if asset else None}) does not resolve")
    texels, _ = _read_texture(asset.resolvedPath, square=False)
    if not dome_table_lobes(texels.shape[0]) or texels.shape[2] < 3:
        raise InputError(f"{asset.resolvedPath}: a dome table has 1 + 2K rows of RGB (K lobes, 1 to "
                         f"{DOME_TABLE_MAX_LOBES}), got {texels.shape}")
    return texels[..., :3]


# --- packaging -----------------------------------------------------------------------------


def write_usdz(asset: str | Path, usdz_path: str | Path) -> Path:
    """Package the asset layer and every file it depends on into one .usdz (atomically)."""
    from pxr import Sdf, UsdUtils

    _plugin.register()
    asset, usdz_path = Path(asset), Path(usdz_path)
    if not asset.is_file():
        raise InputError(f"{asset}: no such file")
    if usdz_path.suffix != ".usdz":
        raise InputError(f"{usdz_path}: a package name must end in .usdz")
    with atomic_path(usdz_path) as tmp:
        if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(asset)), str(tmp)):
            raise InputError(f"{asset}: could not be packaged as usdz")
        mark_file(tmp)
    return usdz_path
