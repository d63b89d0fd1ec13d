"""Validate a USD asset with usd-core's UsdValidation plus usdbrdf's own material checks.

usd-core 26.11 has no ComplianceChecker; validation runs every validator the
registry knows (``GetOrLoadAllValidators``) in one ``ValidationContext``. With
our plugin registered at import, ``usdShadeValidators:ShaderSdrCompliance``
knows the ``UsdBrdfFactoredSurface`` node, and one validator of our own,
``usdbrdf:FactoredMaterialChecker`` (a prim validator on Materials), checks
what only we know: that a Material carrying ``UsdBrdfFactoredMaterialAPI`` is
complete and consistent with its network.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from . import _plugin
from ..textures import scale_problem
from .shader import MAX_ADDITIVE, MAX_TERMS, MAX_TEXTURES, PROJECTION_CODES, RENDER_CONTEXT
from ..openpbr import OPENPBR_NODE_ID
from .mtlx import openpbr_problems

__all__ = ["Issue", "ValidationReport", "validate_asset", "without_baseline", "VALIDATOR_NAME"]

VALIDATOR_NAME = "usdbrdf:FactoredMaterialChecker"


@dataclass(frozen=True)
class Issue:
    """One finding: severity ("error", "warning" or "info"), validator and error names, message, site paths."""

    severity: str
    validator: str
    name: str
    message: str
    sites: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        return {
            "severity": self.severity,
            "validator": self.validator,
            "name": self.name,
            "message": self.message,
            "sites": list(self.sites),
        }


@dataclass
class ValidationReport:
    """All findings for one asset; ``ok`` when there is no error (warnings allowed)."""

    path: str
    issues: list[Issue] = field(default_factory=list)

    @property
    def errors(self) -> list[Issue]:
        return [i for i in self.issues if i.severity == "error"]

    @property
    def warnings(self) -> list[Issue]:
        return [i for i in self.issues if i.severity == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors

    def as_dict(self) -> dict:
        return {
            "path": self.path,
            "ok": self.ok,
            "errors": len(self.errors),
            "warnings": len(self.warnings),
            "issues": [i.as_dict() for i in self.issues],
        }


# --- our own validator -------------------------------------------------------------------


def _factored_material_problems(prim) -> list[tuple[str, str, str, object]]:
    """(severity, name, message, site path) of what is wrong with one Material prim's factored network."""
    from pxr import Sdf, UsdShade

    from ..textures import TextureError

    out = []

    def add(severity, name, message, site=prim):
        out.append((severity, name, message, site.GetPath()))

    material = UsdShade.Material(prim)
    source = material.ComputeSurfaceSource(RENDER_CONTEXT)[0]
    node = UsdShade.Shader(source.GetPrim()) if source else None
    is_ours = bool(node) and node.GetShaderId() == _plugin.NODE_ID
    if not prim.HasAPI(_plugin.SCHEMA_NAME):
        if is_ours:
            add("warning", "MissingFactoredMaterialAPI", f"uses {_plugin.NODE_ID} but lacks {_plugin.SCHEMA_NAME}")
        return out

    def attr(name):
        return prim.GetAttribute(f"usdbrdf:{name}").Get()

    layout = attr("layout")
    if not layout:
        add("error", "MissingLayout", "usdbrdf:layout is empty")
    else:
        from ..factor import get_layout

        try:
            get_layout(str(layout))
        except InputError as exc:
            add("warning", "UnknownLayout", f"usdbrdf:layout: {exc} (readers use the node's own terms)")
    scale = list(attr("scale") or [])
    if len(scale) not in (1, 3):
        add("error", "BadScale", f"usdbrdf:scale must hold 1 or 3 values, got {scale}")
    elif problem := scale_problem(scale):
        add("error", "BadScale", f"usdbrdf:scale {problem}")
    names = list(attr("textureNames") or [])
    if not 1 <= len(names) <= MAX_TEXTURES:
        add("error", "BadTextureNames", f"usdbrdf:textureNames must name 1..{MAX_TEXTURES} textures, got {names}")
    if (attr("resolution") or 0) <= 0:
        add("error", "BadResolution", "usdbrdf:resolution must be positive")
    fallback = material.ComputeSurfaceSource()[0]
    if not fallback or fallback.GetShaderId() != "UsdPreviewSurface":
        from .mtlx import has_openpbr

        if has_openpbr(material):  # convert --fallbacks openpbr: MaterialX renderers have their fallback
            add("warning", "MissingFallback", "outputs:surface does not lead to a UsdPreviewSurface shader: a "
                "renderer that reads neither this plugin, glslfx nor MaterialX draws the material as nothing")
        else:
            add("error", "MissingFallback", "outputs:surface does not lead to a UsdPreviewSurface shader: a "
                "renderer without this plugin draws the material as nothing")
    if not is_ours or node is None:  # is_ours implies a node
        add("error", "MissingFactoredSurface", f"outputs:{RENDER_CONTEXT}:surface does not lead to a {_plugin.NODE_ID} shader")
        return out
    glslfx = material.ComputeSurfaceSource("glslfx")[0]
    code = glslfx.GetSourceCode("glslfx") if glslfx else None
    if not glslfx or glslfx.GetImplementationSource() != "sourceCode" or "-- glslfx" not in (code or ""):
        add("warning", "MissingGlslfxSurface", "outputs:glslfx:surface does not lead to a shader with its "
            "info:glslfx:sourceCode (Storm renders the UsdPreviewSurface fallback, or grey)")

    def value(name):
        inp = node.GetInput(name)
        v = inp.Get() if inp else None
        if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
            add("error", "BadInputType", f"inputs:{name} must be an int, got {type(v).__name__}", node)
            return None
        return v

    terms = value("termCount") or 0
    adds = value("addCount") or 0
    if not 1 <= terms <= MAX_TERMS:
        add("error", "BadTermCount", f"termCount {terms} outside 1..{MAX_TERMS}", node)
    if not 0 <= adds <= MAX_ADDITIVE:
        add("error", "BadAddCount", f"addCount {adds} outside 0..{MAX_ADDITIVE}", node)
    codes = set(PROJECTION_CODES.values())
    used = set()
    for prefix, count in (("term", min(terms, MAX_TERMS)), ("add", min(adds, MAX_ADDITIVE))):
        for k in range(count):
            slot, proj = value(f"{prefix}{k}Texture"), value(f"{prefix}{k}Projection")
            if slot is None or not 0 <= slot < len(names):
                add("error", "BadTextureSlot", f"{prefix}{k}Texture = {slot} names no texture", node)
            else:
                used.add(slot)
            if proj not in codes:
                add("error", "BadProjection", f"{prefix}{k}Projection = {proj} is no projection code", node)
            if prefix == "add":
                inp = node.GetInput(f"add{k}Scale")
                producers = inp.GetValueProducingAttributes() if inp else []
                v = producers[0].Get() if producers else None
                problem = "is missing" if v is None else scale_problem(list(v))
                if problem:
                    add("error", "BadScale", f"inputs:add{k}Scale {problem}", node)
    expected = _expected_resolutions(str(layout or ""), attr("resolution"))
    opened: set[str] = set()
    for slot in sorted(used):
        inp = node.GetInput(f"tex{slot}")
        sources = inp.GetConnectedSources()[0] if inp else []
        tex = UsdShade.Shader(sources[0].source.GetPrim()) if sources else None
        if not tex or tex.GetShaderId() != "UsdUVTexture":
            add("error", "UnconnectedTexture", f"tex{slot} is not connected to a UsdUVTexture", node)
            continue
        csp = tex.GetInput("sourceColorSpace")
        if not csp or csp.Get() != "raw":
            add("error", "TextureNotRaw", "factor textures need sourceColorSpace = raw", tex)
        for wrap in ("wrapS", "wrapT"):
            w = tex.GetInput(wrap)
            if not w or w.Get() != "clamp":
                add("error", "TextureNotClamped", f"factor textures need {wrap} = clamp", tex)
        file_input = tex.GetInput("file")
        # the value comes through the Material's interface input (which variants override)
        producers = file_input.GetValueProducingAttributes() if file_input else []
        asset = producers[0].Get() if producers else None
        if asset is None or not isinstance(asset, Sdf.AssetPath) or not asset.path:
            add("error", "MissingTextureFile", "inputs:file has no asset path", tex)
        elif not asset.resolvedPath:
            add("error", "UnresolvedTextureFile", f"{asset.path} does not resolve", tex)
        elif asset.resolvedPath not in opened:
            opened.add(asset.resolvedPath)
            try:  # the texels themselves: a file that resolves may still be truncated, empty or not a map
                side = _read_resolved_texture(asset.resolvedPath)
            except TextureError as exc:
                add("error", "BadTextureFile", f"{asset.path}: {str(exc).split(': ', 1)[-1]}", tex)
            else:
                want = expected.get(names[slot]) if slot < len(names) else None
                if want is not None and side != want:
                    add("error", "WrongTextureResolution", f"{asset.path}: {side}² texels where the layout's "
                        f"{names[slot]!r} at usdbrdf:resolution has {want}²", tex)
    return out


def _expected_resolutions(layout: str, resolution) -> dict[str, int]:
    """Texels per side of each texture of ``layout`` at ``resolution`` (fixed-size ones keep theirs); {} when the
    layout or resolution is unknown (reported on its own)."""
    from ..factor import get_layout

    if not isinstance(resolution, int) or isinstance(resolution, bool) or resolution <= 0:
        return {}
    try:
        return {t.name: t.resolution for t in get_layout(layout, resolution).textures}
    except InputError:
        return {}


def _read_resolved_texture(resolved: str) -> int:
    """Read a texture the resolver found: a file, or a member of a package (copied to a scratch file that is
    deleted right after, since OpenImageIO reads files only)."""
    import tempfile

    from pxr import Ar

    from ..textures import MAX_TEXTURE_BYTES, TextureError, read_factor_texture

    if not Ar.IsPackageRelativePath(resolved):
        return int(read_factor_texture(resolved)[0].shape[0])
    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
    if asset is None:
        raise TextureError(f"{resolved}: cannot open the packaged texture")
    if asset.GetSize() > MAX_TEXTURE_BYTES:
        raise TextureError(f"{resolved}: {asset.GetSize():,} bytes, larger than any factor texture")
    data = bytes(asset.GetBuffer())
    with tempfile.TemporaryDirectory(prefix="usdbrdf-validate-") as scratch:
        path = Path(scratch) / Path(Ar.SplitPackageRelativePathInner(resolved)[1]).name
        path.write_bytes(data)
        try:
            return int(read_factor_texture(path)[0].shape[0])
        except TextureError as exc:
            raise TextureError(str(exc).replace(str(path), resolved)) from None


def _register_validator() -> None:
    from pxr import UsdValidation

    registry = UsdValidation.ValidationRegistry()
    if registry.HasValidator(VALIDATOR_NAME):
        return
    kinds = {
        "error": UsdValidation.ValidationErrorType.Error,
        "warning": UsdValidation.ValidationErrorType.Warn,
    }

    def task(prim, time_range):
        try:
            from pxr import UsdShade

            problems = _factored_material_problems(prim) + openpbr_problems(UsdShade.Material(prim))
        except Exception as exc:  # a checker bug must show as a finding, not abort validation
            problems = [("error", "CheckerFailed", f"{type(exc).__name__}: {exc}", prim.GetPath())]
        return [
            UsdValidation.ValidationError(
                name, kinds[severity], [UsdValidation.ValidationErrorSite(prim.GetStage(), site)], message
            )
            for severity, name, message, site in problems
        ]

    metadata = UsdValidation.ValidatorMetadata(
        name=VALIDATOR_NAME,
        doc=f"Materials with {_plugin.SCHEMA_NAME}: complete schema fields and a consistent {_plugin.NODE_ID} network.",
        keywords=["usdbrdf"],
        schemaTypes=["UsdShadeMaterial"],
    )
    registry.RegisterPrimValidator(metadata, task)


# --- running ---------------------------------------------------------------------------------


def _glslfx_unknown_here(err, sites) -> bool:
    """usd-core's "sourceType 'glslfx' not found in sdrRegistry" on our Storm node: true of a process without
    Hydra (usd-core ships no glslfx parser), not of the asset; Storm parses it (scripts/storm_render.py)."""
    return (str(err.GetName()) == "MissingSourceTypeInRegistry" and "'glslfx'" in err.GetMessage()
            and bool(sites) and all(s.split(".")[0].endswith("/FactoredSurfaceStorm") for s in sites))


def _openpbr_unknown_here(err) -> bool:
    """usd-core's "shaderId 'ND_open_pbr_surface_surfaceshader' … not found in sdrRegistry": usd-core ships no
    MaterialX Sdr parser; the network is checked against the MaterialX library instead (:mod:`.mtlx`)."""
    return (str(err.GetName()) == "MissingShaderIdInRegistry" and f"'{OPENPBR_NODE_ID}'" in err.GetMessage())


def _severity(kind) -> str:
    from pxr import UsdValidation

    T = UsdValidation.ValidationErrorType
    return {T.Error: "error", T.Warn: "warning", T.Info: "info"}.get(kind, "info")


def _layer_of(path: Path) -> Path:
    """The layer to open: ``path`` itself, or the one USD file at the top of an asset folder."""
    if path.is_dir():
        layers = sorted(p for p in path.iterdir() if p.is_file() and p.suffix in (".usd", ".usda", ".usdc", ".usdz"))
        if len(layers) != 1:
            raise InputError(f"{path}: an asset folder must hold exactly one USD layer at its top, found {len(layers)}")
        return layers[0]
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    return path


def tf_reason(exc) -> str:
    """The last quoted reason of a ``pxr.Tf.ErrorException`` (its text is one line per diagnostic, with C++
    file names), as one line."""
    reasons = re.findall(r": '(.*)'\s*$", str(exc).strip(), flags=re.M)
    return " ".join((reasons[-1] if reasons else str(exc)).split())


def open_readable_stage(path: Path):
    """``Usd.Stage.Open`` of a layer, or one InputError naming it when USD cannot read it (the layer's own
    reason, :func:`tf_reason`): the one way ``validate`` and :func:`usdbrdf.usd.material.open_stage` open."""
    from pxr import Tf, Usd

    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:
        raise InputError(f"{path}: not a readable USD layer ({tf_reason(exc)})") from None
    if stage is None:
        raise InputError(f"{path}: not a readable USD layer")
    return stage


def validate_asset(path: str | Path) -> ValidationReport:
    """Run all registered validators on the asset at ``path`` (a layer, a .usdz or an asset folder).

    Raises InputError when there is nothing readable to validate.
    """
    from pxr import Tf, UsdValidation

    _plugin.register()
    _register_validator()
    path = _layer_of(Path(path))
    stage = open_readable_stage(path)
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    report = ValidationReport(str(path))
    try:
        errors = list(UsdValidation.ValidationContext(validators).Validate(stage))
    except Tf.ErrorException:
        # a validator that opens what the stage reaches (an unselected variant's reference, say) met a layer
        # that does not parse: run them one by one, so that one such layer costs its own finding, not the report
        errors = []
        for validator in validators:
            try:
                errors += list(UsdValidation.ValidationContext([validator]).Validate(stage))
            except Tf.ErrorException as exc:
                report.issues.append(Issue(severity="error", validator=validator.GetMetadata().name,
                                           name="UnreadableLayer", message=tf_reason(exc)))
    for err in errors:
        if err.HasNoError():
            continue
        validator = err.GetValidator()
        sites = tuple(
            str(site.GetProperty().GetPath() if site.IsProperty() else site.GetPrim().GetPath())
            for site in err.GetSites()
            if site.IsValid() and (site.IsPrim() or site.IsProperty())
        )
        severity = _severity(err.GetType())
        if _glslfx_unknown_here(err, sites):
            severity = "info"  # this process has no Hydra, so no glslfx parser; Storm has one
        elif _openpbr_unknown_here(err):
            severity = "info"  # no MaterialX parser in usd-core; our validator checks it against MaterialX
        report.issues.append(
            Issue(
                severity=severity,
                validator=validator.GetMetadata().name if validator else "",
                name=str(err.GetName()),
                message=err.GetMessage(),
                sites=sites,
            )
        )
    report.issues.sort(key=lambda i: ({"error": 0, "warning": 1}.get(i.severity, 2), i.validator, i.name, i.sites, i.message))
    return report


def without_baseline(report: ValidationReport, baseline: ValidationReport) -> tuple[ValidationReport, int]:
    """The findings of ``report`` that ``baseline`` (the scene a conversion started from) does not have, and how
    many were left out: what the conversion added. Findings match on severity, validator, name, sites and message,
    with every layer named in a message (``@…@``, ``<…>``, quoted paths) cut to its file name and "root layer <…>"
    written alike, since the output is another file that names the scene's layers by other paths."""

    def key(issue: Issue) -> tuple:
        message = re.sub(r"([@<'])([^@<>']*[/\\])([^/\\@<>']+)(?=[@>'])", r"\1\3", issue.message)
        message = re.sub(r"root layer <[^>]*>", "root layer <root>", message)
        return issue.severity, issue.validator, issue.name, issue.sites, message

    seen = {key(i) for i in baseline.issues}
    kept = [i for i in report.issues if key(i) not in seen]
    return ValidationReport(report.path, kept), len(report.issues) - len(kept)
