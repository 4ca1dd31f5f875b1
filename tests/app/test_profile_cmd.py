"""``optctl profile``: YAML segment lists, figures as JSON, one-line errors."""

import json

from optctl.app.cli import main


def test_profile_yaml_reports_times_and_ramp_violations(tmp_path, capsys):
    path = tmp_path / "path.yaml"
    path.write_text("segments:\n  - {type: line, length: 3.0}\n"
                    "  - {type: arc, radius: 1.0, angle: 1.57}\n"
                    "  - {type: spin, angle: -1.57}\n")
    plot = tmp_path / "p.png"
    assert main(["profile", str(path), "--json", "--plot", str(plot)]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert abs(figures["toppra_time_s"] / figures["time_s"] - 1) < 5e-3
    assert figures["ramp_time_s"] < figures["time_s"]  # it ignores the arc's limits...
    assert figures["limit_violations_ramp"]["lateral_accel"] > 0.5  # ...and breaks them
    assert plot.stat().st_size > 1000


def test_profile_bad_yaml_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("segments: [{type: arc, radius: 1.0}]\n")
    assert main(["profile", str(path)]) == 2
    assert "missing key 'angle'" in capsys.readouterr().err


def test_profile_reads_the_last_path_list_of_a_bag(tmp_path, capsys):
    from optctl.core.messages import PathList
    from planning import segments as sg
    from robot_io.recording import BagRecorder

    lim = sg.SegmentLimits(1.0, 1.2, 0.5, 0.5)
    bag = tmp_path / "run"
    with BagRecorder(bag) as recorder:
        recorder.write("path_list", PathList(0.0, 1, (sg.line(0, 0, 0, 1.0, lim),)))
        recorder.write("path_list", PathList(1.0, 2, (sg.line(0, 0, 0, 6.0, lim),)))
    assert main(["profile", str(bag), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["segments"] == 1
    # 6 m at 0.5 m/s² up to 1 m/s: 2 s + 2 s ramps and 4 m of cruise
    assert abs(figures["time_s"] - 8.0) < 1e-9


def test_profile_takes_a_reverse_line_as_its_own_motion(tmp_path, capsys):
    path = tmp_path / "back.yaml"
    path.write_text("segments:\n  - {type: reverse, length: 1.0, max_speed: 0.3}\n"
                    "  - {type: line, length: 1.0, max_speed: 0.3}\n")
    assert main(["profile", str(path), "--json"]) == 0
    out = capsys.readouterr().out
    figures = json.loads(out.strip().splitlines()[-1])
    assert "  1 (m, segments 1..1)" in out  # a rest between backing out and driving on
    assert abs(figures["toppra_time_s"] / figures["time_s"] - 1) < 5e-3
