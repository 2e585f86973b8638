"""Captures on disk: round trips, the GenPose++ / graspnet / contact_graspnet variants, and
every bad file answered by a one-line CaptureError that names the file.

``MATRIX`` (the bad-input rows) has the shape ``tests/write_bad_input_doc.py`` reads.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
import pytest
from bad_input_cells import Cell, params

from perception.frames.capture import Capture, CaptureError, Intrinsics, read_capture, write_capture

H, W = 48, 64


def _capture(seed: int = 0) -> Capture:
    """A 64x48 capture: a tilted plane 0.5-0.9 m away, two instances, a camera pose."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W]
    depth = (0.5 + 0.4 * u / W + 0.05 * v / H + rng.uniform(0, 1e-3, (H, W))).astype(np.float32)
    depth[:2] = 0.0  # a strip with no reading
    mask = np.zeros((H, W), np.int32)
    mask[10:20, 5:25], mask[25:40, 30:60] = 1, 3
    c, s = np.cos(0.3), np.sin(0.3)
    T = np.array([[c, -s, 0, 0.4], [s, c, 0, -0.1], [0, 0, 1, 0.7], [0, 0, 0, 1.0]])
    return Capture(
        color=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        depth=depth,
        intrinsics=Intrinsics(fx=60.0, fy=61.0, cx=31.5, cy=23.0, width=W, height=H),
        T_world_cam=T,
        mask=mask,
        categories={1: "mug", 3: "bowl"},
    )


@pytest.mark.parametrize("depth_format", ["png", "npy", "exr"])
def test_write_read_round_trip(tmp_path, depth_format):
    original = _capture()
    write_capture(tmp_path / "c", original, depth_format=depth_format, gt={"objects": []})
    back = read_capture(tmp_path / "c")
    np.testing.assert_array_equal(back.color, original.color)
    error = np.abs(back.depth.astype(float) - original.depth)
    # PNG holds whole millimetres; the float formats hold the float32 metres themselves.
    assert error.max() <= (5e-4 + 1e-6 if depth_format == "png" else 0.0)
    np.testing.assert_array_equal(back.depth == 0, original.depth == 0)
    assert back.depth.dtype == np.float32 and back.mask.dtype == np.int32
    np.testing.assert_array_equal(back.mask, original.mask)
    assert back.categories == original.categories
    assert back.intrinsics == original.intrinsics
    np.testing.assert_allclose(back.T_world_cam, original.T_world_cam, atol=1e-12)
    assert json.loads((tmp_path / "c" / "gt.json").read_text()) == {"objects": []}


def test_write_refuses_an_existing_capture_unless_overwrite(tmp_path):
    write_capture(tmp_path, _capture(0), depth_format="npy")
    with pytest.raises(FileExistsError, match="already holds a capture"):
        write_capture(tmp_path, _capture(1))
    write_capture(tmp_path, _capture(1), overwrite=True)  # replaces depth.npy by depth.png
    assert not (tmp_path / "depth.npy").exists()
    np.testing.assert_array_equal(read_capture(tmp_path).color, _capture(1).color)


def test_points_cam_reproject_onto_their_pixels():
    capture = _capture()
    points = capture.points_cam(capture.mask == 3)
    v, u = np.nonzero((capture.mask == 3) & (capture.depth > 0))
    k = capture.intrinsics
    np.testing.assert_allclose(k.fx * points[:, 0] / points[:, 2] + k.cx, u, atol=1e-9)
    np.testing.assert_allclose(k.fy * points[:, 1] / points[:, 2] + k.cy, v, atol=1e-9)
    np.testing.assert_allclose(points[:, 2], capture.depth[v, u], rtol=1e-7)
    assert len(capture.points_cam()) == int((capture.depth > 0).sum())


def _write_exr(path: Path, channels: dict[str, np.ndarray]) -> None:
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {k: v.astype(np.float32) for k, v in channels.items()}).write(str(path))


def _genpose(directory: Path, prefix: str = "000000", seed: int = 0) -> Capture:
    """Writes a capture in the Omni6DPose naming; returns what it holds."""
    directory.mkdir(parents=True, exist_ok=True)
    c = _capture(seed)
    cv2.imwrite(str(directory / f"{prefix}_color.png"), c.color[..., ::-1])
    depth = c.depth.copy()
    depth[depth == 0] = 1e10  # a rendered background
    depth[5, 5] = np.nan
    _write_exr(directory / f"{prefix}_depth.exr", {"R": depth, "G": depth, "B": depth})
    ids = c.mask / 255.0
    _write_exr(directory / f"{prefix}_mask.exr", {"R": ids, "G": ids, "B": ids})
    meta = {
        "camera": {
            "intrinsics": c.intrinsics.to_dict() | {"width": float(W), "height": float(H)},
            "quaternion": [1, 0, 0, 0],
            "translation": [0, 0, 0],
        },
        "objects": {
            "1_mug_01": {"meta": {"class_name": "mug", "oid": "mug_01"}, "is_valid": True},
            "3_bowl_07": {"meta": {"class_name": "bowl", "oid": "bowl_07"}, "is_valid": True},
            "9_can_02": {"meta": {"class_name": "can", "oid": "can_02"}, "is_valid": False},
        },
        "scene_dataset": "synthetic",
    }
    (directory / f"{prefix}_meta.json").write_text(json.dumps(meta))
    return c


@pytest.mark.parametrize("which", ["folder", "prefix", "file"])
def test_genpose_naming(tmp_path, which):
    truth = _genpose(tmp_path / "demo")
    path = {
        "folder": tmp_path / "demo",
        "prefix": tmp_path / "demo" / "000000",
        "file": tmp_path / "demo" / "000000_depth.exr",
    }[which]
    capture = read_capture(path)
    np.testing.assert_array_equal(capture.color, truth.color)
    np.testing.assert_array_equal(capture.mask, truth.mask)
    # The background sentinel and the NaN pixel read as no reading; the rest is metres.
    expected = truth.depth.copy()
    expected[5, 5] = 0.0
    np.testing.assert_array_equal(capture.depth, expected)
    assert capture.categories == {1: "mug", 3: "bowl"}  # id 9 is not in the mask
    assert capture.intrinsics == truth.intrinsics and capture.T_world_cam is None


def test_genpose_folder_with_several_prefixes_takes_dir_prefix(tmp_path):
    _genpose(tmp_path, "000000", seed=0)
    second = _genpose(tmp_path, "000001", seed=1)
    with pytest.raises(CaptureError, match=r"holds 2 captures \(000000, 000001\); pass one"):
        read_capture(tmp_path)
    np.testing.assert_array_equal(read_capture(tmp_path / "000001").color, second.color)


def test_graspnet_factor_depth_and_depth_scale(tmp_path):
    c = _capture()
    write_capture(tmp_path, c)
    raw = np.round(c.depth * 10000).astype(np.uint16)  # units of 0.1 mm
    cv2.imwrite(str(tmp_path / "depth.png"), raw)
    meta = json.loads((tmp_path / "meta.json").read_text())
    for key, value in (("factor_depth", [[10000.0]]), ("depth_scale", 1e-4)):
        meta.pop("depth_scale", None)
        (tmp_path / "meta.json").write_text(json.dumps(meta | {key: value}))
        np.testing.assert_allclose(read_capture(tmp_path).depth, raw * 1e-4, rtol=1e-6)


def test_depth_scale_in_either_convention_reads_the_same_depth(tmp_path):
    # RealSense reports metres per unit (0.001); Open3D takes units per metre (1000). A
    # value above 1 can only be the second, and the capture says how it was read.
    c = _capture()
    write_capture(tmp_path, c)
    meta = json.loads((tmp_path / "meta.json").read_text())
    read = {}
    for value in (0.001, 1000):
        (tmp_path / "meta.json").write_text(json.dumps(meta | {"depth_scale": value}))
        read[value] = read_capture(tmp_path)
    np.testing.assert_array_equal(read[0.001].depth, read[1000].depth)
    np.testing.assert_allclose(read[1000].depth, c.depth, atol=6e-4)
    assert "read as metres per unit" in read[0.001].depth_units
    assert read[1000].depth_units.startswith("0.001 m per unit (depth_scale 1000 read as units")


def test_npz_capture(tmp_path):
    c = _capture()
    np.savez(tmp_path / "a.npz", depth=c.depth, K=c.intrinsics.K, rgb=c.color, segmap=c.mask)
    capture = read_capture(tmp_path / "a.npz")
    np.testing.assert_array_equal(capture.depth, c.depth)
    np.testing.assert_array_equal(capture.mask, c.mask)
    np.testing.assert_array_equal(capture.color, c.color)
    assert capture.intrinsics == c.intrinsics
    np.savez(tmp_path / "b.npz", depth=c.depth, K=c.intrinsics.K)
    assert (read_capture(tmp_path / "b.npz").color == 128).all()


def test_a_minority_of_nan_depth_is_no_reading(tmp_path):
    c = _capture()
    depth = c.depth.copy()
    depth[:20] = np.nan  # 42% of the pixels
    depth[30, 3] = np.inf
    write_capture(tmp_path, c, depth_format="npy")
    np.save(tmp_path / "depth.npy", depth)
    back = read_capture(tmp_path).depth
    assert (back[:20] == 0).all() and back[30, 3] == 0
    np.testing.assert_array_equal(back[20:][back[20:] > 0], depth[20:][back[20:] > 0])


# -- bad files -----------------------------------------------------------------------------


def _edit_meta(edit):
    def corrupt(d: Path) -> Path:
        meta = json.loads((d / "meta.json").read_text())
        edit(meta)
        (d / "meta.json").write_text(json.dumps(meta))
        return d

    return corrupt


def _set_meta(**values):
    return _edit_meta(lambda meta: meta.update(values))


def _write(name: str, data):
    def corrupt(d: Path) -> Path:
        if isinstance(data, bytes):
            (d / name).write_bytes(data)
        elif isinstance(data, str):
            (d / name).write_text(data)
        elif name.endswith(".exr"):
            _write_exr(d / name, {"Y": data})
        else:
            cv2.imwrite(str(d / name), data)
        return d

    return corrupt


def _float_depth(name: str, data: np.ndarray):
    """Replace depth.png by float depth file ``name`` (metres: no depth_scale in meta)."""

    def corrupt(d: Path) -> Path:
        (d / "depth.png").unlink()
        _edit_meta(lambda meta: meta.pop("depth_scale"))(d)
        if name.endswith(".npy"):
            np.save(d / name, data, allow_pickle=True)
        else:
            _write_exr(d / name, {"Y": data})
        return d

    return corrupt


def _remove(*names: str):
    """Delete these files (a bare name: that name + .json)."""

    def corrupt(d: Path) -> Path:
        for name in names:
            (d / (name if "." in name else f"{name}.json")).unlink()
        return d

    return corrupt


def _remove_then(name: str, then):
    def corrupt(d: Path) -> Path:
        return then(_remove(name)(d))

    return corrupt


def _depth_npy(edit):
    def make(d: Path) -> Path:
        depth = _capture().depth.astype(np.float64)
        edit(depth)
        return _float_depth("depth.npy", depth.astype(np.float32))(d)

    return make


def _truncated(name: str):
    def corrupt(d: Path) -> Path:
        (d / name).write_bytes((d / name).read_bytes()[:60])
        return d

    return corrupt


def _mask_exr(d: Path) -> Path:
    (d / "mask.png").unlink()
    _write_exr(d / "mask.exr", {"Y": _capture().mask / 255.0 + 0.001})
    return d


def _nowhere(d: Path) -> Path:
    return d.parent / "nowhere"


def _empty(d: Path) -> Path:
    (d.parent / "empty").mkdir()
    return d.parent / "empty"


def _notes(d: Path) -> Path:
    (d / "notes.txt").write_text("hello")
    return d / "notes.txt"


def _several(d: Path) -> Path:
    for prefix in ("a", "b"):
        (d / f"{prefix}_color.png").write_bytes(b"")
    for name in ("color.png", "depth.png"):
        (d / name).unlink()
    return d


def _npz(K):
    def make(d: Path) -> Path:
        arrays = {"depth": _capture().depth} | ({} if K is None else {"K": K})
        np.savez(d.parent / "c.npz", **arrays)
        return d.parent / "c.npz"

    return make


_T_SCALED = (np.diag([2.0, 2.0, 2.0, 1.0])).tolist()
_MM = (_capture().depth * 1000).astype(np.float32)
_INTS = np.where(_capture().depth > 0, 1, 0).astype(np.uint16)  # metres rounded to integers

# case: a function (a valid capture folder) -> the path to read
READ = [
    Cell("no-path", "a path that does not exist", "CaptureError", "no such capture", _nowhere),
    Cell("empty", "an empty folder", "CaptureError", "(found: nothing)", _empty),
    Cell(
        "no-depth",
        "no depth file",
        "CaptureError",
        "missing depth: depth.png or depth.npy or depth.exr (found: categories.json, color.png",
        _remove("depth.png"),
    ),
    Cell(
        "no-meta", "no meta.json", "CaptureError", "missing meta: meta.json", _remove("meta.json")
    ),
    Cell("no-color", "no colour image", "CaptureError", "color.jpg", _remove("color.png")),
    Cell(
        "two-depths",
        "depth.png and depth.exr",
        "CaptureError",
        "2 depth files (depth.png, depth.exr); keep one",
        _write("depth.exr", _capture().depth),
    ),
    Cell("not-capture", "a file of another kind", "CaptureError", "not a capture file", _notes),
    Cell(
        "several",
        "a folder of several GenPose++ captures",
        "CaptureError",
        "holds 2 captures (a, b); pass one as",
        _several,
    ),
    Cell(
        "depth-size",
        "depth smaller than the colour image",
        "CaptureError",
        "32x24 pixels, but",
        _write("depth.png", np.full((24, 32), 700, np.uint16)),
    ),
    Cell(
        "mask-size",
        "mask larger than the colour image",
        "CaptureError",
        "128x96 pixels, but",
        _write("mask.png", np.zeros((96, 128), np.uint8)),
    ),
    Cell(
        "meta-size",
        "meta.json's width disagrees with the images",
        "CaptureError",
        "intrinsics are for 640x48 images but",
        _set_meta(width=640, cx=320.0),
    ),
    Cell(
        "color-grey",
        "a grey colour image",
        "CaptureError",
        "has 1 channel(s); save it as 3-channel RGB",
        _write("color.png", np.zeros((H, W), np.uint8)),
    ),
    Cell(
        "color-16bit",
        "a 16-bit colour image",
        "CaptureError",
        "is uint16 (16-bit); save it as 8-bit RGB",
        _write("color.png", np.zeros((H, W, 3), np.uint16)),
    ),
    Cell(
        "color-corrupt",
        "a truncated colour PNG",
        "CaptureError",
        "cannot be decoded as an image",
        _truncated("color.png"),
    ),
    Cell(
        "depth-8bit",
        "an 8-bit depth PNG",
        "CaptureError",
        "depth PNG is uint8; it must be 16-bit",
        _write("depth.png", np.full((H, W), 200, np.uint8)),
    ),
    Cell(
        "depth-3ch",
        "a 3-channel 16-bit depth PNG",
        "CaptureError",
        "depth must be one channel (H, W), got shape (48, 64, 3)",
        _write("depth.png", np.full((H, W, 3), 700, np.uint16)),
    ),
    Cell(
        "depth-mm-float",
        "float depth in millimetres",
        "CaptureError",
        "looks like millimetres read as metres. depth.npy must hold metres: divide",
        _float_depth("depth.npy", _MM),
    ),
    Cell(
        "depth-mm-exr",
        "EXR depth in millimetres, beyond 1 m",
        "CaptureError",
        "every reading lies beyond 1000 m; is the depth in millimetres?",
        _float_depth("depth.exr", np.where(_MM > 0, _MM + 1000, 0)),
    ),
    Cell(
        "depth-metre-ints",
        "uint16 depth holding whole metres",
        "CaptureError",
        "every reading is within 1 cm of the camera (max 0.001 m at 0.001 m per unit); "
        "were metres stored as integers?",
        _write("depth.png", _INTS),
    ),
    Cell(
        "depth-zero",
        "all-zero depth",
        "CaptureError",
        "the depth is all zero",
        _write("depth.png", np.zeros((H, W), np.uint16)),
    ),
    Cell(
        "depth-nan",
        "NaN over most of the depth",
        "CaptureError",
        "of the depth is NaN or infinite; mark missing readings with 0",
        _depth_npy(lambda d: d.__setitem__(slice(0, 30), np.nan)),
    ),
    Cell(
        "depth-inf",
        "+inf over all the depth",
        "CaptureError",
        "100% of the depth is NaN or infinite",
        _depth_npy(lambda d: d.fill(np.inf)),
    ),
    Cell(
        "depth-negative",
        "negative depth",
        "CaptureError",
        "negative depth (min -0.2 m)",
        _depth_npy(lambda d: d.__setitem__((3, 3), -0.2)),
    ),
    Cell(
        "depth-pickle",
        "a pickled depth.npy",
        "CaptureError",
        "holds pickled Python objects, which are never loaded",
        _float_depth("depth.npy", np.array([{"depth": 1}], dtype=object)),
    ),
    Cell(
        "depth-exr-corrupt",
        "a depth.exr that is not EXR",
        "CaptureError",
        "cannot be read as an EXR image",
        _remove_then("depth.png", _write("depth.exr", b"not an exr file at all")),
    ),
    Cell("fx-zero", "fx = 0", "CaptureError", "focal lengths must be positive", _set_meta(fx=0)),
    Cell("fx-text", "fx as text", "CaptureError", "fx must be a number", _set_meta(fx="60")),
    Cell(
        "fx-times-10",
        "fx and fy ten times too large (confident poses of squeezed objects before)",
        "CaptureError",
        "give a 5.3 x 4.0 degree field of view for the 64x48 image, outside the 10-170 degrees",
        _set_meta(fx=690.0, fy=690.0),
    ),
    Cell(
        "fx-huge",
        "fx = 1e12",
        "CaptureError",
        "intrinsics fx=1e+12, fy=61 give a 0.0 x 43.0 degree field of view",
        _set_meta(fx=1e12),
    ),
    Cell(
        "fx-tiny",
        "fx = 1e-9 (blamed on millimetres before)",
        "CaptureError",
        "intrinsics fx=1e-09, fy=61 give a 180.0 x 43.0 degree field of view",
        _set_meta(fx=1e-9),
    ),
    Cell(
        "fy-missing",
        "no fy",
        "CaptureError",
        "intrinsics lack ['fy']",
        _edit_meta(lambda m: m.pop("fy")),
    ),
    Cell(
        "cx-outside",
        "a principal point outside the image",
        "CaptureError",
        "principal point (640.0, 23.0) lies outside the 64x48 image",
        _set_meta(cx=640.0),
    ),
    Cell("width-fraction", "width 64.5", "CaptureError", "positive integer", _set_meta(width=64.5)),
    Cell(
        "meta-malformed",
        "malformed JSON",
        "CaptureError",
        "malformed JSON at line 1, column 2",
        _write("meta.json", "{fx: 60}"),
    ),
    Cell(
        "meta-list",
        "meta.json holding a list",
        "CaptureError",
        "must hold a JSON object, got list",
        _write("meta.json", "[1, 2]"),
    ),
    Cell(
        "T-scaled",
        "T_world_cam scaled by 2",
        "CaptureError",
        "T_world_cam is not a rigid transform",
        _set_meta(T_world_cam=_T_SCALED),
    ),
    Cell(
        "T-shape",
        "T_world_cam with 3 rows",
        "CaptureError",
        "T_world_cam must be a finite 4x4 matrix, got (3, 4)",
        _set_meta(T_world_cam=np.eye(4)[:3].tolist()),
    ),
    Cell(
        "scale-negative",
        "depth_scale < 0",
        "CaptureError",
        "depth_scale must be a positive number, got -0.001",
        _set_meta(depth_scale=-0.001),
    ),
    Cell(
        "scale-disagree",
        "depth_scale and factor_depth that disagree",
        "CaptureError",
        "depth_scale 0.001 m/unit and factor_depth 10000.0 units/m disagree",
        _set_meta(factor_depth=10000.0),
    ),
    Cell(
        "mask-rgb",
        "a colour mask",
        "CaptureError",
        "the mask has 3 channels (a colour or palette PNG?); save instance ids as a single",
        _write("mask.png", np.zeros((H, W, 3), np.uint8)),
    ),
    Cell(
        "mask-exr-fraction",
        "an EXR mask of non-integer ids",
        "CaptureError",
        "mask values are not instance ids",
        _mask_exr,
    ),
    Cell(
        "categories-absent-id",
        "categories.json naming an id the mask lacks",
        "CaptureError",
        "ids [9] are not in",
        _write("categories.json", json.dumps({"1": "mug", "9": "can"})),
    ),
    Cell(
        "categories-key",
        "a categories.json key that is no id",
        "CaptureError",
        """entry 'mug': 'bowl' is not "id": "category" with id >= 1""",
        _write("categories.json", json.dumps({"mug": "bowl"})),
    ),
    Cell(
        "categories-malformed",
        "malformed categories.json",
        "CaptureError",
        "malformed JSON",
        _write("categories.json", '{"1": "mug",}'),
    ),
    Cell(
        "categories-no-mask",
        "categories.json without a mask",
        "CaptureError",
        "categories name mask ids, but the capture has no mask",
        _remove("mask.png"),
    ),
    Cell(
        "genpose-objects",
        "an Omni6DPose objects table without class names",
        "CaptureError",
        "object '1' needs a mask id and meta.class_name",
        _set_meta(objects={"1_mug": {"oid": "x"}}),
    ),
    Cell("npz-no-K", "a .npz without K", "CaptureError", "lacks ['K']", _npz(None)),
    Cell("npz-K", "a .npz with a (4, 4) K", "CaptureError", "K must be (3, 3)", _npz(np.eye(4))),
]


@pytest.mark.parametrize("cell", params(READ))
def test_read_capture_refuses(tmp_path, cell):
    directory = tmp_path / "capture"
    write_capture(directory, _capture())
    path = cell.case(directory)
    with pytest.raises(CaptureError) as info:
        read_capture(path)
    message = str(info.value)
    assert cell.message in message
    assert "\n" not in message
    assert str(tmp_path) in message  # it names the file (or folder) at fault


def test_garbled_files_raise_capture_error_only(tmp_path):
    # Each capture file cut at random lengths or overwritten with random bytes: the reader
    # answers CaptureError (or reads a still-valid file), never another exception.
    rng = np.random.default_rng(0)
    refused = 0
    for trial in range(30):
        directory = tmp_path / f"t{trial}"
        write_capture(directory, _capture(trial), depth_format=("png", "npy", "exr")[trial % 3])
        victim = sorted(directory.iterdir())[trial % 5]
        data = victim.read_bytes()
        if trial % 2:
            data = data[: int(rng.integers(len(data)))]
        else:
            data = rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8).tobytes()
        victim.write_bytes(data)
        try:
            read_capture(directory)
        except CaptureError as err:
            assert "\n" not in str(err)
            refused += 1
    assert refused >= 25  # nearly every garbled file is noticed


def test_capture_checks_arrays_built_in_code():
    c = _capture()
    with pytest.raises(CaptureError, match="depth must be"):
        Capture(c.color, (c.depth * 1000).astype(np.uint16), c.intrinsics)
    with pytest.raises(CaptureError, match="not a rigid transform"):
        Capture(c.color, c.depth, c.intrinsics, T_world_cam=2 * np.eye(4))
    with pytest.raises(CaptureError, match="finite and >= 0"):
        Capture(c.color, np.full((H, W), np.nan, np.float32), c.intrinsics)
    with pytest.raises(CaptureError, match="categories name mask ids"):
        Capture(c.color, c.depth, c.intrinsics, categories={1: "mug"})


MATRIX = [("perception.frames.capture.read_capture", "test_read_capture_refuses", READ)]


def test_shipped_example_reads_and_its_truth_fits_its_mask():
    root = Path(__file__).resolve().parents[2] / "docs" / "examples" / "capture"
    capture = read_capture(root)
    gt = json.loads((root / "gt.json").read_text())
    assert sum(p.stat().st_size for p in root.iterdir()) < 1_000_000
    assert 3 <= len(gt["objects"]) <= 4
    assert set(np.unique(capture.mask)) == {0} | {o["id"] for o in gt["objects"]}
    for o in gt["objects"]:
        assert capture.categories[o["id"]] == o["category"]
        assert o["num_points"] == int(((capture.mask == o["id"]) & (capture.depth > 0)).sum())
        T = np.asarray(o["T_cam_obj"])
        local = (capture.points_cam(capture.mask == o["id"]) - T[:3, 3]) @ T[:3, :3]
        # Noisy depth (the pipeline's sensor model): most points within 1 cm of the box.
        inside = (np.abs(local) <= np.asarray(o["size"]) / 2 + 0.01).all(axis=1)
        assert inside.mean() > 0.9
