"""UsdUVTexture as the verifier draws it (usdbrdf.verify.uv_texture): the lookup rule against closed forms, the
file reading (orientation, sRGB), and the preview pass's GPU lookup against the CPU one on a textured scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from usdbrdf.errors import InputError
from usdbrdf.verify.uv_texture import UvTexture, read_uv_texture

SCENES = Path(__file__).resolve().parent / "data" / "scenes"


def _texture(wrap=("clamp", "clamp"), scale=(1.0,) * 4, bias=(0.0,) * 4) -> UvTexture:
    """2 × 2 texels: (row t = 0) 1, 2; (row t = 1) 3, 4 in every channel."""
    texels = np.array([[1.0, 2.0], [3.0, 4.0]])[..., None].repeat(4, axis=-1).astype(np.float32)
    return UvTexture(texels, wrap, scale, bias, "two_by_two")


def test_texel_centres_return_texels_and_midpoints_their_mean():
    tex = _texture()
    got = tex.sample([(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75), (0.5, 0.5), (0.5, 0.25)])[:, 0]
    np.testing.assert_allclose(got, [1.0, 2.0, 3.0, 4.0, 2.5, 1.5])


def test_each_wrap_mode_beyond_the_edge():
    st = [(1.25, 0.25), (-0.25, 0.25), (0.75, 1.75), (2.0, 0.25)]
    # clamp: the edge texel; repeat: the opposite one, with period 1; mirror: reflected about the edge;
    # black: the border is 0 (half way between the last texel centre and the edge: half of it)
    np.testing.assert_allclose(_texture(("clamp", "clamp")).sample(st)[:, 0], [2.0, 1.0, 4.0, 2.0])
    np.testing.assert_allclose(_texture(("repeat", "repeat")).sample(st)[:, 0], [1.0, 2.0, 4.0, 1.5])
    np.testing.assert_allclose(_texture(("mirror", "mirror")).sample(st)[:, 0], [2.0, 1.0, 2.0, 1.0])
    black = _texture(("black", "black")).sample([(1.25, 0.25), (1.0, 0.25), (0.75, 1.0), (3.0, 3.0)])[:, 0]
    np.testing.assert_allclose(black, [0.0, 1.0, 2.0, 0.0])


def test_scale_and_bias_apply_after_the_lookup():
    tex = _texture(scale=(2.0, 0.5, 1.0, 1.0), bias=(0.1, 0.2, 0.3, 0.0))
    np.testing.assert_allclose(tex.sample([(0.75, 0.75)])[0], [8.1, 2.2, 4.3, 4.0])


def _write(path: Path, pixels: np.ndarray, fmt: str) -> Path:
    import OpenImageIO as oiio

    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(str(path))
    assert out is not None
    out.open(str(path), oiio.ImageSpec(w, h, c, fmt))
    out.write_image(pixels)
    out.close()
    return path


def test_files_read_top_row_at_t_one_and_8bit_as_srgb_under_auto(tmp_path):
    png = _write(tmp_path / "a.png", np.array([[[128, 0, 255]], [[0, 64, 0]]], dtype=np.uint8), "uint8")
    srgb = read_uv_texture(png, ("clamp", "clamp"), (1.0,) * 4, (0.0,) * 4)
    # IEC 61966-2-1: 128/255 -> 0.21586, 64/255 -> 0.05127
    np.testing.assert_allclose(srgb.sample([(0.5, 0.75)])[0, :3], [0.21586, 0.0, 1.0], atol=1e-4)  # file's top row
    np.testing.assert_allclose(srgb.sample([(0.5, 0.25)])[0, :3], [0.0, 0.05127, 0.0], atol=1e-4)
    raw = read_uv_texture(png, ("clamp", "clamp"), (1.0,) * 4, (0.0,) * 4, color_space="raw")
    np.testing.assert_allclose(raw.sample([(0.5, 0.75)])[0, :3], [128 / 255, 0.0, 1.0], atol=1e-6)
    exr = _write(tmp_path / "a.exr", np.array([[[0.5]], [[2.0]]], dtype=np.float32), "float")
    linear = read_uv_texture(exr, ("useMetadata", "useMetadata"), (1.0,) * 4, (0.0,) * 4)
    assert linear.wrap == ("clamp", "clamp")  # Storm clamps where the file says nothing
    np.testing.assert_allclose(linear.sample([(0.5, 0.75), (0.5, 0.25)])[:, :4],
                               [[0.5, 0.5, 0.5, 1.0], [2.0, 2.0, 2.0, 1.0]])


def test_bad_files_and_modes_are_one_clear_error(tmp_path):
    with pytest.raises(InputError, match="cannot open texture"):
        read_uv_texture(tmp_path / "missing.exr", ("clamp", "clamp"), (1.0,) * 4, (0.0,) * 4)
    with pytest.raises(InputError, match="not a regular file"):
        read_uv_texture(tmp_path, ("clamp", "clamp"), (1.0,) * 4, (0.0,) * 4)
    exr = _write(tmp_path / "b.exr", np.ones((2, 2, 3), dtype=np.float32), "float")
    with pytest.raises(InputError, match="wrap mode 'wobble'"):
        read_uv_texture(exr, ("wobble", "clamp"), (1.0,) * 4, (0.0,) * 4)
    nan = _write(tmp_path / "nan.exr", np.full((2, 2, 3), np.nan, dtype=np.float32), "float")
    with pytest.raises(InputError, match="non-finite"):
        read_uv_texture(nan, ("clamp", "clamp"), (1.0,) * 4, (0.0,) * 4)


@pytest.mark.parametrize("scene", ["textured", "textured_srgb"])
def test_textured_materials_draw_on_the_gpu_as_the_cpu_evaluates_them(scene):
    """The preview pass's GLSL lookup (texelFetch, the same rule) against the CPU reference of the plain textured
    material, pixel by pixel, and the texture visible: the material's pixels are not one colour."""
    from usdbrdf.verify import compare
    from usdbrdf.verify.run import VerifyOptions, evaluate_reference, load, render_passes

    opts = VerifyOptions.checked(None, size=128, frames=0, table_shape=None)
    loaded = load(SCENES / f"{scene}.usda", opts)
    rendered = render_passes(loaded, opts)
    ref = evaluate_reference(loaded, rendered, opts)
    textured = [k for k, m in enumerate(loaded.materials) if m.preview.textures]
    assert len(textured) == 1 and loaded.materials[textured[0]].entry.preview["diffuseColor"].startswith("texture")
    mask = rendered.gbuf.material == textured[0]
    assert mask.sum() > 500
    assert compare.max_rel_diff(rendered.checks["factored"], ref.cpu["factored"], mask) < 2e-3
    assert compare.max_rel_diff(rendered.images["fallback"], ref.radiance, mask) < 2e-3
    chroma = ref.radiance[mask] / np.maximum(ref.radiance[mask].sum(axis=1, keepdims=True), 1e-9)
    assert float(chroma.std(axis=0).max()) > 0.05
    assert not any("drawn at their defaults" in n for n in loaded.scene.notes)


def test_a_texture_that_does_not_read_is_a_note_not_the_end_of_the_check(tmp_path):
    """A studio scene whose plain material names a broken texture file still verifies: the input is drawn at its
    value or default, and the notes name the input, the node and why."""
    import shutil

    from usdbrdf.verify.run import VerifyOptions, load

    shutil.copytree(SCENES, tmp_path / "scenes")
    (tmp_path / "scenes" / "textures" / "tiles.exr").write_bytes(b"not an image at all")
    opts = VerifyOptions.checked(None, size=64, frames=0, table_shape=None)
    loaded = load(tmp_path / "scenes" / "textured.usda", opts)
    tiles = next(m for m in loaded.materials if m.path == "/World/TexLooks/Tiles")
    assert tiles.preview.textures == {} and len(tiles.preview.unreadable) == 3
    note = next(n for n in loaded.scene.notes if n.startswith("/World/TexLooks/Tiles"))
    assert "diffuseColor <- /World/TexLooks/Tiles/Tex" in note and "tiles.exr" in note and "cannot open" in note
