"""ROS map_server maps (YAML + image) read as map_server reads them, written as map_saver
writes them, and as simulated worlds."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from optctl.core.errors import FormatError
from robot_io.formats.map_server import read_map_yaml, write_map_yaml
from robot_io.sim.world import load_world

# a 2 x 4 image: top row, then bottom row (the image's row 0 is the map's top, max y)
PIXELS = np.array([[0, 254, 205, 100],
                   [255, 10, 160, 60]], dtype=np.uint8)


def map_files(tmp_path, mode="trinary", negate=0, free="0.196", yaw="0.0", extra=""):
    cv2.imwrite(str(tmp_path / "floor.pgm"), PIXELS)
    # as the map_server documentation lays a map out
    text = (f"image: floor.pgm\nresolution: 0.05\norigin: [-1.0, -2.0, {yaw}]\n"
            f"negate: {negate}\noccupied_thresh: 0.65\nfree_thresh: {free}\n{extra}")
    if mode is not None:
        text += f"mode: {mode}\n"
    path = tmp_path / "floor.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def test_trinary_scale_raw_and_negate_as_map_server_defines_them(tmp_path):
    m = read_map_yaml(map_files(tmp_path, mode=None))  # trinary is the default
    assert (m.resolution_m, m.origin_x, m.origin_y) == (0.05, -1.0, -2.0)
    # p = (255 - v) / 255: 0 -> 1.0 occupied; 254, 255 -> ~0 free; 205 -> 0.196 unknown
    np.testing.assert_array_equal(m.cells[1], [100, 0, -1, -1])  # the top row, now row 1
    np.testing.assert_array_equal(m.cells[0], [0, 100, -1, 100])  # 10, 160 -> 0.37, 60
    scale = read_map_yaml(map_files(tmp_path, mode="scale"))
    assert 1 <= scale.cells[0, 2] <= 99 and 1 <= scale.cells[1, 3] <= 99
    assert scale.cells[1, 3] > scale.cells[0, 2]  # darker: likelier occupied
    raw = read_map_yaml(map_files(tmp_path, mode="raw"))
    np.testing.assert_array_equal(raw.cells[1], [0, -1, -1, 100])
    np.testing.assert_array_equal(raw.cells[0], [-1, 10, -1, 60])
    negated = read_map_yaml(map_files(tmp_path, negate=1))  # p = v / 255
    np.testing.assert_array_equal(negated.cells[1], [0, 100, 100, -1])


@pytest.mark.parametrize("change, words", [
    (dict(yaw="0.5"), "yaw"), (dict(mode="bayes"), "mode"), (dict(free="0.9"), "free_thresh"),
    (dict(free="nan"), "free_thresh")])
def test_a_map_yaml_map_server_would_refuse_is_a_clear_error(tmp_path, change, words, capfd):
    with pytest.raises(FormatError, match=words):
        read_map_yaml(map_files(tmp_path, **change))
    (tmp_path / "bare.yaml").write_text("image: none.pgm\nresolution: 0.05\n", "utf-8")
    with pytest.raises(FormatError, match="origin"):
        read_map_yaml(tmp_path / "bare.yaml")
    (tmp_path / "lost.yaml").write_text(
        "image: none.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n", "utf-8")
    with pytest.raises(FormatError, match="not found"):
        read_map_yaml(tmp_path / "lost.yaml")
    assert capfd.readouterr().err == ""  # the error is the one line: no OpenCV warning


def test_what_we_write_reads_back_cell_for_cell(tmp_path):
    rng = np.random.default_rng(3)
    cells = rng.choice(np.array([100, 0, -1], dtype=np.int8), size=(40, 70))
    image = write_map_yaml(tmp_path / "saved.yaml", cells, 0.1, 2.5, -3.0)
    assert image.name == "saved.pgm"
    assert set(np.unique(cv2.imread(str(image), cv2.IMREAD_UNCHANGED))) <= {0, 205, 254}
    back = read_map_yaml(tmp_path / "saved.yaml")
    np.testing.assert_array_equal(back.cells, cells)
    assert (back.resolution_m, back.origin_x, back.origin_y) == (0.1, 2.5, -3.0)


def test_a_map_is_a_world_whose_unknown_is_solid(tmp_path):
    world = load_world(map_files(tmp_path))
    truth = world.occupancy(0.05)
    def at(col, row):  # noqa: E306 - the map's cell centres in metres
        x, y = -1.0 + (col + 0.5) * 0.05, -2.0 + (row + 0.5) * 0.05
        c, r = truth.world_to_cell(np.array([x]), np.array([y]))
        return int(truth.cells[r[0], c[0]])
    assert at(0, 1) == 100 and at(1, 1) == 0 and at(2, 1) == 100  # occupied, free, unknown
    assert at(0, 0) == 0 and at(1, 0) == 100 and at(2, 0) == 100 and at(3, 0) == 100
    # sim.map_unknown_solid: false, for a map whose unknown is open ground
    open_ground = load_world(map_files(tmp_path), map_unknown_solid=False).occupancy(0.05)
    c, r = open_ground.world_to_cell(np.array([-1.0 + 2.5 * 0.05]), np.array([-2.0 + 0.075]))
    assert open_ground.cells[r[0], c[0]] == 0  # the unknown cell (2, 1) is free now
