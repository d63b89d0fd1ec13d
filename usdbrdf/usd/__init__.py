"""USD side of usdbrdf: the factored-material API schema, the shader node, asset authoring and validation.

Importing this package registers usdbrdf's USD plugin (the
``UsdBrdfFactoredMaterialAPI`` schema with Plug, the ``UsdBrdfFactoredSurface``
node with Sdr); import it before anything else in the process uses the USD
schema registry (see :mod:`usdbrdf.usd._plugin`). Outside Python, point
``PXR_PLUGINPATH_NAME`` at :data:`SCHEMA_DIR` for the schema.

* :func:`write_material_asset` / :func:`read_material_asset` — a factorization
  to an asset folder (layer + EXR textures) and back;
* :func:`write_usdz` — package an asset;
* :func:`validate_asset` — usd-core's validators plus ours;
* :func:`glsl_source`, :func:`glsl_uniforms`, :func:`texture_slots` — what a
  GLSL renderer (the verifier) needs to draw a factorization with
  ``shaders/factored_brdf.glsl``.
"""

from __future__ import annotations

from ._plugin import GLSL_PATH, GLSLFX_PATH, NODE_ID, SCHEMA_DIR, SCHEMA_NAME, PluginError, register

register()

from .material import (  # noqa: E402  (after registration, by design)
    VARIANT_SET,
    find_factored_materials,
    read_dome_table,
    read_material_asset,
    texture_file_name,
    write_fallback_asset,
    write_material_asset,
    write_usdz,
)
from .shader import (  # noqa: E402
    MAX_ADDITIVE,
    MAX_TERMS,
    MAX_TEXTURES,
    PROJECTION_CODES,
    RENDER_CONTEXT,
    glsl_source,
    glsl_uniforms,
    texture_slots,
)
from .validate import Issue, ValidationReport, validate_asset  # noqa: E402

__all__ = [
    "register",
    "PluginError",
    "SCHEMA_NAME",
    "NODE_ID",
    "SCHEMA_DIR",
    "GLSL_PATH",
    "GLSLFX_PATH",
    "RENDER_CONTEXT",
    "MAX_TEXTURES",
    "MAX_TERMS",
    "MAX_ADDITIVE",
    "PROJECTION_CODES",
    "glsl_source",
    "glsl_uniforms",
    "texture_slots",
    "VARIANT_SET",
    "write_material_asset",
    "write_fallback_asset",
    "read_material_asset",
    "read_dome_table",
    "write_usdz",
    "find_factored_materials",
    "texture_file_name",
    "validate_asset",
    "ValidationReport",
    "Issue",
]
