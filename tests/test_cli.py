"""Bad command-line input: one clear line, a non-zero exit, before any work, no files left."""
import numpy as np
import pytest

from experiments import train


@pytest.mark.parametrize("kind", ["missing", "random-npz", "not-npz"])
def test_bad_clip_weights_are_refused_up_front(kind, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "w.npz"
    if kind == "random-npz":
        np.savez(path, a=np.zeros(3))
    elif kind == "not-npz":
        path.write_bytes(b"not a zip file")
    with pytest.raises(SystemExit) as e:
        train.parse_args(["--task", "block-insertion", "--method", "two-stream", "--preset", "small",
                          "--clip-weights", str(path), "--run-dir", str(tmp_path / "run")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--clip-weights:" in err and "leave out --clip-weights" in err
    assert {"missing": "not found", "random-npz": "lack 275 of the 275",
            "not-npz": "not a readable .npz"}[kind] in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if kind == "missing" else ["w.npz"])


def test_clip_weights_with_the_transporter_are_refused(capsys):
    with pytest.raises(SystemExit):
        train.parse_args(["--task", "block-insertion", "--method", "transporter",
                          "--clip-weights", "x.npz"])
    assert "applies to --method two-stream" in capsys.readouterr().err
