"""vertexpulse.io.images: frames of a segmented movie from TIFF stacks, PNGs, .npy and Cellpose
files, folders and glob patterns; every failure a TissueError naming the file."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import tifffile

from vertexpulse.errors import TissueError
from vertexpulse.io.images import natural_key, read_frames


def labels(seed: int, shape=(6, 7), dtype=np.uint16) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 50, size=shape).astype(dtype)


def test_natural_key_orders_numbers_as_numbers():
    names = ["t10.png", "t2.png", "T1.png", "t1b.png", "t01.png", "a.png"]
    # t01 and T1 tie as numbers and case-folded text; the name itself breaks the tie
    assert sorted(names, key=natural_key) == ["a.png", "T1.png", "t01.png", "t1b.png",
                                              "t2.png", "t10.png"]
    assert sorted(["frame10", "frame2"], key=natural_key) == ["frame2", "frame10"]


def test_multipage_tiff_gives_one_frame_per_page(tmp_path):
    stack = np.stack([labels(k) for k in range(3)])
    path = tmp_path / "movie.tif"
    tifffile.imwrite(path, stack, photometric="minisblack")
    frames, names = read_frames([path])
    assert names == [f"{path}[page {k}]" for k in range(3)]
    for k in range(3):
        assert frames[k].dtype == np.uint16
        np.testing.assert_array_equal(frames[k], stack[k])


def test_single_page_tiff_and_imagej_stack(tmp_path):
    one = labels(1, dtype=np.int32)
    tifffile.imwrite(tmp_path / "one.tiff", one)
    frames, names = read_frames([str(tmp_path / "one.tiff")])
    assert names == [str(tmp_path / "one.tiff")]
    np.testing.assert_array_equal(frames[0], one)
    assert frames[0].dtype == np.int32
    stack = np.stack([labels(k, dtype=np.uint8) for k in range(4)])
    tifffile.imwrite(tmp_path / "ij.tif", stack, imagej=True, metadata={"axes": "TYX"})
    frames, names = read_frames([tmp_path / "ij.tif"])
    assert len(frames) == 4 and names[3].endswith("ij.tif[page 3]")
    np.testing.assert_array_equal(np.stack(frames), stack)


def test_tiff_written_page_by_page(tmp_path):
    """Pages written one by one are separate TIFF series: every one is a frame."""
    path = tmp_path / "pages.tif"
    with tifffile.TiffWriter(path) as tif:
        for k in range(3):
            tif.write(labels(k))
    frames, names = read_frames([path])
    assert names == [f"{path}[page {k}]" for k in range(3)]
    for k in range(3):
        np.testing.assert_array_equal(frames[k], labels(k))
    with tifffile.TiffWriter(tmp_path / "mixed.tif") as tif:
        tif.write(labels(0))
        tif.write(labels(1, shape=(6, 8)))
    with pytest.raises(TissueError, match=r"mixed\.tif\[page 1\]: frame 1 is 6x8, the first "
                                          r"frame \(.*mixed\.tif\[page 0\]\) is 6x7"):
        read_frames([tmp_path / "mixed.tif"])


def test_folder_of_pngs_in_natural_order(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    written = {}
    for k in range(1, 13):
        written[k] = labels(k, dtype=np.uint16)
        iio.imwrite(folder / f"t{k}.png", written[k])
    (folder / "notes.txt").write_text("not an image")
    frames, names = read_frames([folder])
    assert names == [str(folder / f"t{k}.png") for k in range(1, 13)]
    for k, frame in zip(range(1, 13), frames):
        assert frame.dtype == np.uint16
        np.testing.assert_array_equal(frame, written[k])


def test_glob_pattern_expanded_and_sorted(tmp_path):
    for k in (10, 2, 1):
        iio.imwrite(tmp_path / f"m{k}.png", labels(k, dtype=np.uint8))
    frames, names = read_frames([str(tmp_path / "m*.png")])
    assert names == [str(tmp_path / f"m{k}.png") for k in (1, 2, 10)]
    np.testing.assert_array_equal(frames[2], labels(10, dtype=np.uint8))


def test_npy_2d_3d_bool_and_sources_in_order(tmp_path):
    two = labels(3, dtype=np.int64)
    three = np.stack([labels(4, dtype=np.int64), labels(5, dtype=np.int64)])
    mask = labels(6) > 25
    np.save(tmp_path / "a.npy", two)
    np.save(tmp_path / "b.npy", three)
    np.save(tmp_path / "c.npy", mask)
    frames, names = read_frames([tmp_path / "b.npy", tmp_path / "a.npy", tmp_path / "c.npy"])
    assert names == [f"{tmp_path / 'b.npy'}[frame 0]", f"{tmp_path / 'b.npy'}[frame 1]",
                     str(tmp_path / "a.npy"), str(tmp_path / "c.npy")]
    np.testing.assert_array_equal(frames[0], three[0])
    np.testing.assert_array_equal(frames[1], three[1])
    np.testing.assert_array_equal(frames[2], two)
    assert frames[2].dtype == np.int64
    assert frames[3].dtype == np.uint8
    np.testing.assert_array_equal(frames[3], mask.astype(np.uint8))


def test_cellpose_seg_npy_gives_masks(tmp_path):
    masks = labels(7, dtype=np.uint16)
    path = tmp_path / "img_seg.npy"
    np.save(path, {"masks": masks, "outlines": masks * 0, "filename": "img.tif"},
            allow_pickle=True)
    frames, names = read_frames([path])
    assert names == [str(path)]
    np.testing.assert_array_equal(frames[0], masks)


def test_grey_rgb_png_and_palette_png_accepted(tmp_path):
    lab = labels(8, dtype=np.uint8)
    iio.imwrite(tmp_path / "grey.png", np.stack([lab] * 3, axis=-1))
    frames, _ = read_frames([tmp_path / "grey.png"])
    np.testing.assert_array_equal(frames[0], lab)
    from PIL import Image

    image = Image.fromarray(lab, mode="P")
    image.putpalette(list(range(256))[::-1] * 3)
    image.save(tmp_path / "palette.png")
    frames, _ = read_frames([tmp_path / "palette.png"])
    np.testing.assert_array_equal(frames[0], lab)


# ----------------------------------------------------------------------------------------------
# errors: every one a TissueError naming the file
# ----------------------------------------------------------------------------------------------
def test_missing_file(tmp_path):
    with pytest.raises(TissueError, match=r"nope\.tif: no such file"):
        read_frames([tmp_path / "nope.tif"])


def test_glob_matching_nothing(tmp_path):
    with pytest.raises(TissueError, match=r"\*\.png: pattern matches no files"):
        read_frames([str(tmp_path / "*.png")])


def test_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(TissueError, match=r"empty: folder holds no image files"):
        read_frames([tmp_path / "empty"])


@pytest.mark.parametrize("name", ["bad.tif", "bad.png", "bad.npy", "bad_seg.npy"])
def test_corrupt_file(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(b"\x00\x01garbage, not an image" * 5)
    with pytest.raises(TissueError, match=rf"{name}: cannot be read"):
        read_frames([path])


def test_pickled_npy_refused_unless_seg(tmp_path):
    path = tmp_path / "dict.npy"
    np.save(path, {"masks": np.zeros((3, 3))}, allow_pickle=True)
    with pytest.raises(TissueError, match=r"dict\.npy: holds Python objects"):
        read_frames([path])


def test_seg_without_masks(tmp_path):
    path = tmp_path / "x_seg.npy"
    np.save(path, {"outlines": np.zeros((3, 3))}, allow_pickle=True)
    with pytest.raises(TissueError, match=r"x_seg\.npy: .*without a 'masks' entry"):
        read_frames([path])


def test_unsupported_type(tmp_path):
    path = tmp_path / "a.jpg"
    path.write_bytes(b"jpeg")
    with pytest.raises(TissueError, match=r"a\.jpg: unsupported image type '\.jpg'"):
        read_frames([path])


def test_colour_png_refused(tmp_path):
    rgb = np.stack([labels(1, dtype=np.uint8), labels(2, dtype=np.uint8),
                    labels(3, dtype=np.uint8)], axis=-1)
    iio.imwrite(tmp_path / "rgb.png", rgb)
    with pytest.raises(TissueError, match=r"rgb\.png: a colour \(RGB\) image"):
        read_frames([tmp_path / "rgb.png"])


def test_colour_tiff_stack_refused_naming_page(tmp_path):
    rgb = np.zeros((2, 5, 6, 3), np.uint8)
    rgb[1, ..., 0] = 9
    tifffile.imwrite(tmp_path / "rgb.tif", rgb, photometric="rgb")
    with pytest.raises(TissueError, match=r"rgb\.tif\[page 1\]: a colour \(RGB\) image"):
        read_frames([tmp_path / "rgb.tif"])
    # planar (separated) RGB is colour too, not a 3-page stack
    planar = np.stack([labels(1, dtype=np.uint8), labels(2, dtype=np.uint8),
                       labels(3, dtype=np.uint8)])
    tifffile.imwrite(tmp_path / "planar.tif", planar, photometric="rgb", planarconfig="separate")
    with pytest.raises(TissueError, match=r"planar\.tif: a colour \(RGB\) image"):
        read_frames([tmp_path / "planar.tif"])
    # grey RGB pages are fine: one channel is taken
    grey = np.repeat(labels(4, dtype=np.uint8)[None, :, :, None], 3, axis=-1)
    tifffile.imwrite(tmp_path / "grey.tif", grey, photometric="rgb")
    frames, _ = read_frames([tmp_path / "grey.tif"])
    np.testing.assert_array_equal(frames[0], labels(4, dtype=np.uint8))


def test_not_2d_refused(tmp_path):
    np.save(tmp_path / "four.npy", np.zeros((2, 3, 4, 5), np.uint8))
    with pytest.raises(TissueError, match=r"four\.npy: not a 2-D image"):
        read_frames([tmp_path / "four.npy"])
    np.save(tmp_path / "x_seg.npy", {"masks": np.zeros((2, 3, 4), np.uint8)}, allow_pickle=True)
    with pytest.raises(TissueError, match=r"x_seg\.npy: not a 2-D image"):
        read_frames([tmp_path / "x_seg.npy"])


def test_frames_of_different_shapes(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for k in range(3):
        iio.imwrite(folder / f"t{k}.png", np.zeros((256, 256), np.uint8))
    iio.imwrite(folder / "t3.png", np.zeros((256, 300), np.uint8))
    t0 = Path(folder / "t0.png")
    with pytest.raises(TissueError) as err:
        read_frames([folder])
    assert str(err.value) == (f"{folder / 't3.png'}: frame 3 is 256x300, the first frame "
                              f"({t0}) is 256x256")


def test_stack_page_of_other_shape_names_page(tmp_path):
    tifffile.imwrite(tmp_path / "a.tif", np.zeros((2, 4, 4), np.uint8), photometric="minisblack")
    tifffile.imwrite(tmp_path / "b.tif", np.zeros((2, 4, 5), np.uint8), photometric="minisblack")
    with pytest.raises(TissueError, match=r"b\.tif\[page 0\]: frame 2 is 4x5"):
        read_frames([tmp_path / "a.tif", tmp_path / "b.tif"])


def test_no_sources():
    with pytest.raises(TissueError, match="no image files given"):
        read_frames([])
