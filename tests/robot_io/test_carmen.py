"""CARMEN log reader: the record types, gzip, and bad lines counted with their numbers."""

from __future__ import annotations

import gzip
import math

import numpy as np
import pytest

from optctl.core.errors import FormatError
from robot_io.formats.carmen import CarmenLog, CarmenOdom, CarmenScan, read_scans

RL1 = ("ROBOTLASER1 0 -1.57 3.14 0.0175 30.0 0.01 0 3 1.5 2.5 3.5 0 0.1 0.2 0.3 0.4 0.5 0.6 "
       "0.2 0.0 0.5 0.5 0.1 13.0 host 13.0")
LOG = f"""# a comment
PARAM robot_frontlaser_offset 0.0 nohost 0
ODOM 1.0 2.0 0.5 0.3 0.1 0.0 10.0 host 10.0
FLASER 4 1.0 2.0 3.0 81.83 0.1 0.2 0.3 0.4 0.5 0.6 11.0 host 11.0
FLASER 4 1.0 2.0
FLASER 4 1.0 2.0 x 4.0 0.1 0.2 0.3 0.4 0.5 0.6 12.0 host 12.0
{RL1}
LASER_READING 3 1.0 1.1 1.2 5.0 6.0 -0.5 14.0
ODOM 7.0 8.0 0.2 15.0
NEFF 29.9
ODOM 1.0 nan 0.5 0.3 0.1 0.0 16.0 host 16.0
"""


def write(tmp_path, text, name="log.txt", zipped=False):
    path = tmp_path / (name + (".gz" if zipped else ""))
    if zipped:
        with gzip.open(path, "wt") as f:
            f.write(text)
    else:
        path.write_text(text)
    return path


@pytest.mark.parametrize("zipped", [False, True])
def test_records_parse_and_bad_lines_are_counted(tmp_path, zipped):
    log = CarmenLog(write(tmp_path, LOG, zipped=zipped))
    records = list(log)
    scans = [r for r in records if isinstance(r, CarmenScan)]
    odoms = [r for r in records if isinstance(r, CarmenOdom)]
    assert [s.kind for s in scans] == ["FLASER", "ROBOTLASER1", "LASER_READING"]
    f = scans[0]
    assert f.line == 4 and f.stamp == 11.0 and (f.x, f.y, f.theta) == (0.1, 0.2, 0.3)
    assert (f.odom_x, f.odom_y, f.odom_theta) == (0.4, 0.5, 0.6)
    assert f.angle_min == -math.pi / 2 and f.angle_increment == pytest.approx(math.pi / 4)
    np.testing.assert_allclose(f.ranges, [1, 2, 3, 81.83], rtol=1e-6)
    r = scans[1]
    assert r.angle_min == -1.57 and r.angle_increment == 0.0175 and r.range_max == 30.0
    assert (r.x, r.y, r.theta, r.odom_x) == (0.1, 0.2, 0.3, 0.4) and r.stamp == 13.0
    g = scans[2]
    assert (g.x, g.y, g.theta, g.stamp) == (5.0, 6.0, -0.5, 14.0) and len(g.ranges) == 3
    assert [(o.x, o.y, o.stamp) for o in odoms] == [(1.0, 2.0, 10.0), (7.0, 8.0, 15.0)]
    assert odoms[0].tv == 0.3 and math.isnan(odoms[1].tv)
    assert log.skipped == {"truncated": 1, "malformed": 2}
    assert [line for line, _ in log.problems] == [5, 6, 11]
    assert "line 5" in log.report()
    message = f.to_message(stamp=3.0, range_max=80.0)
    assert message.stamp == 3.0 and message.valid().tolist() == [True, True, True, False]


def test_strict_mode_names_the_line(tmp_path):
    path = write(tmp_path, LOG)
    with pytest.raises(FormatError, match=r"log\.txt:5: FLASER: truncated"):
        list(CarmenLog(path, strict=True))


def test_cut_off_gzip_is_counted_not_fatal(tmp_path):
    whole = write(tmp_path, LOG * 200, zipped=True).read_bytes()
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(whole[: len(whole) // 2])
    log = CarmenLog(cut)
    scans = list(log.scans())
    assert 0 < len(scans) < 600 and log.skipped.get("truncated_file") == 1


def test_missing_file_is_a_format_error(tmp_path):
    with pytest.raises(FormatError, match="file not found"):
        list(read_scans(tmp_path / "nope.log"))


def test_real_corrected_logs(shared_data):
    folder = shared_data / "carmen"
    for name, count, beams in (("intel", 910, 180), ("aces", 440, 180)):
        log = CarmenLog(folder / f"{name}-corrected.log.gz", kinds=("FLASER",))
        scans = list(log.scans())
        assert len(scans) == count and not log.skipped
        assert {len(s.ranges) for s in scans} == {beams}
        assert scans[0].angle_increment == pytest.approx(math.radians(1.0))
        poses = np.array([(s.x, s.y, s.theta) for s in scans])
        assert np.isfinite(poses).all() and np.ptp(poses[:, :2], axis=0).min() > 10.0
