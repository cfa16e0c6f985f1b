"""Every error type: OSError for files, ValueError for values and shapes, with the CLI's
messages."""
import json

import numpy as np
import pytest

import delan
from conftest import DATA, ROOT, run_cli


def cli_error(*args):
    p = run_cli(*args, check=False)
    assert p.returncode != 0
    return p.stderr


def test_missing_dataset_is_file_not_found(tmp_path):
    missing = tmp_path / "nope.npz"
    with pytest.raises(FileNotFoundError) as e:
        delan.Dataset.from_npz(missing)
    assert str(missing) in str(e.value)


def test_corrupt_dataset_is_oserror(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip archive")
    with pytest.raises(OSError) as e:
        delan.Dataset.from_npz(bad)
    assert str(bad) in str(e.value)


def test_checkpoint_errors_are_oserror(tmp_path, cli_checkpoint):
    with pytest.raises(FileNotFoundError):
        delan.load(tmp_path / "none")
    ck, _ = cli_checkpoint
    edited = tmp_path / "edited"
    edited.mkdir()
    for f in ck.iterdir():
        (edited / f.name).write_bytes(f.read_bytes())
    cfg = json.loads((edited / "config.json").read_text())
    cfg["model"]["network"]["width"] += 1
    (edited / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(OSError) as e:
        delan.load(edited)
    # The CLI refuses it with the same words.
    msg = str(e.value)
    assert "checkpoint" in msg
    stderr = cli_error("eval", "--checkpoint", edited, "--data", DATA)
    assert msg.split(": ", 1)[1][:40] in stderr


def test_saving_over_a_checkpoint_needs_force(tmp_path, cli_checkpoint):
    ck, _ = cli_checkpoint
    m = delan.load(ck)
    m.save(tmp_path / "a")
    with pytest.raises(OSError, match="force"):
        m.save(tmp_path / "a")
    m.save(tmp_path / "a", force=True)


def test_unknown_prior_has_the_cli_message(tmp_path):
    ds = delan.Dataset.from_npz(DATA)
    with pytest.raises(ValueError) as e:
        delan.train(ds, prior="nope", epochs=1)
    stderr = cli_error("train", "--data", DATA, "--out", tmp_path / "never", "--prior", "nope", "--epochs", "1")
    assert "unknown prior 'nope'" in str(e.value)
    assert "unknown prior 'nope'" in stderr


def test_unknown_options_are_named():
    ds = delan.Dataset.from_npz(DATA)
    with pytest.raises(ValueError, match="unknown option.*epoch_count, widht"):
        delan.train(ds, widht=3, epoch_count=2)
    with pytest.raises(ValueError, match="Model.save"):
        delan.train(ds, out="x")
    with pytest.raises(ValueError, match="unknown option.*robt"):
        delan.online(robt="wam7")
    # A value of the wrong type is a ValueError naming the option and the value.
    with pytest.raises(ValueError, match="width = \"wide\": invalid type"):
        delan.train(ds, width="wide")
    with pytest.raises(ValueError, match="keep_last_batch.*expected a boolean"):
        delan.train(ds, keep_last_batch="yes")
    with pytest.raises(ValueError, match="epochs = -1"):
        delan.train(ds, epochs=-1)
    with pytest.raises(ValueError, match="clock.*sometimes"):
        delan.online(clock="sometimes")
    with pytest.raises(ValueError, match="not an option value"):
        delan.train(ds, width=object())


def test_bad_shapes_and_values(cli_checkpoint):
    ck, _ = cli_checkpoint
    m = delan.load(ck)
    with pytest.raises(ValueError, match=r"'q' must have shape \(N, 2\)"):
        m.inverse(np.zeros((4, 3)), np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="'qd' has 3 rows"):
        m.inverse(np.zeros((4, 2)), np.zeros((3, 2)), np.zeros((4, 2)))
    q = np.zeros((4, 2))
    q[2, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite value at index 5"):
        m.inverse(q, np.zeros((4, 2)), np.zeros((4, 2)))
    p = m.predictor()
    with pytest.raises(ValueError, match="length"):
        p.inverse(np.zeros(3), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="non-finite"):
        p.inverse(np.array([np.inf, 0.0]), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError):
        delan.Dataset.from_arrays(np.zeros((10, 2)), np.zeros((9, 2)), np.zeros((10, 2)))
    with pytest.raises(ValueError):
        delan.Dataset.from_arrays(np.zeros(10), np.zeros(10), np.zeros(10))
    with pytest.raises(ValueError, match="exactly one"):
        delan.Dataset.from_npz(DATA).split(test=["e"], test_tail=0.1)


def test_sim_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown robot 'nope'"):
        delan.sim.Robot.by_name("nope")
    with pytest.raises(OSError):
        delan.sim.Robot.from_urdf(tmp_path / "none.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='weird'><parent link='a'/><child link='b'/></joint><link name='b'/></robot>")
    with pytest.raises(ValueError, match="weird"):
        delan.sim.Robot.from_urdf(bad)
    r = delan.sim.Robot.by_name("two-link")
    with pytest.raises(ValueError, match="shape"):
        r.rnea(np.zeros(3), np.zeros(3), np.zeros(3))


def test_messages_name_keyword_arguments_not_cli_flags(tmp_path):
    # The core's messages name the CLI's flags; from Python they name the keyword that does
    # the same thing.
    ds = delan.Dataset.from_npz(DATA)
    model = delan.train(ds, epochs=1, width=8)
    model.save(tmp_path / "ck")
    with pytest.raises(OSError, match=r"pass force=True") as e:
        model.save(tmp_path / "ck")
    assert "--force" not in str(e.value)
    csv = tmp_path / "log.csv"
    csv.write_text("q0,q1,qd0,qd1,tau0,tau1\n1,2,3,4,5,6\n")
    with pytest.raises(ValueError, match=r"pass header=True") as e:
        delan.Dataset.from_csv(csv, columns="q=0:2,qd=2:4,tau=4:6", rate="100")
    assert "--" not in str(e.value)


def test_a_thread_count_past_the_bound_is_refused_at_import():
    # The CLI's bound (1 to 4x the logical CPUs) holds for Python's RAYON_NUM_THREADS too:
    # 2000 threads on 2 cores made a 0.3 s training take minutes.
    import os, subprocess, sys

    env = dict(os.environ, RAYON_NUM_THREADS="100000")
    p = subprocess.run([sys.executable, "-c", "import delan"], env=env, capture_output=True, text=True)
    assert p.returncode != 0
    assert "RAYON_NUM_THREADS=100000: must be 1 to" in p.stderr, p.stderr
    env["RAYON_NUM_THREADS"] = "1"
    p = subprocess.run([sys.executable, "-c", "import delan"], env=env, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
