import json

from flexarm_drake.study.cli import main


def test_task0_from_the_command_line(tmp_path, capsys):
    assert main(["run", "task0", "--quick", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "task0" / "free_response.png").stat().st_size > 10_000
    summary = json.loads((tmp_path / "task0" / "summary.json").read_text())
    assert summary["linearization_stable"] is True
    assert 0.0 < summary["max_discrete_continuous_gap"] < 0.1
    assert "task0" in capsys.readouterr().out


def test_info(capsys):
    assert main(["info"]) == 0
    from importlib import metadata

    out = capsys.readouterr().out
    assert f"Drake {metadata.version('drake')}" in out and "m1 = 1.5" in out
