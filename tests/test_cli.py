"""The `dacsac-lite` entry point (dacsac_lite.cli): one line for every expected error, exit status 2 for bad
usage and 1 for failed work, `--debug` / `DACSAC_DEBUG=1` for the traceback (finding 7 of issue 18)."""

import pytest

from dacsac_lite.cli import main


def _fails(capsys, argv, status):
    assert main(argv) == status
    err = capsys.readouterr().err
    assert err.startswith("dacsac-lite: error: ") and err.count("\n") == 1 and "Traceback" not in err
    return err


def test_expected_errors_are_one_line(tmp_path, capsys):
    missing = tmp_path / "missing.pt"
    err = _fails(capsys, ["infer", "--checkpoint", str(missing), "--input", str(tmp_path), "--out", str(tmp_path / "o")], 1)
    assert err == f"dacsac-lite: error: checkpoint not found: {missing}\n"
    err = _fails(capsys, ["train", "--set", "train.lr=nan"], 2)  # a config no run can use: bad usage
    assert "train.lr" in err and "finite" in err
    (tmp_path / "bad.yaml").write_text("train:\n  lr: [1\n")
    err = _fails(capsys, ["train", "--config", str(tmp_path / "bad.yaml")], 2)
    assert str(tmp_path / "bad.yaml") in err and "<unicode string>" not in err and "line 3" in err


def test_argparse_errors_are_one_line_with_status_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["infer", "--checkpoint", "c.pt", "--input", "x", "--out", "y", "--fps", "0"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err == "dacsac-lite: error: infer: argument --fps: must be a positive finite number, got 0 (see --help)\n"


def test_debug_shows_the_traceback(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        main(["--debug", "export", str(tmp_path / "a.pt"), str(tmp_path / "b.pt")])
    monkeypatch.setenv("DACSAC_DEBUG", "1")
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        main(["export", str(tmp_path / "a.pt"), str(tmp_path / "b.pt")])
