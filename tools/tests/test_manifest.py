"""tools/manifest.py against stores built here: complete, a missing seed, a changed file, and
runs of two profiles."""
import json
import os
import subprocess
import sys

TOOL = os.path.join(os.path.dirname(__file__), "..", "manifest.py")
SHA = "ab" * 32


def store(root, index, count, runs, sha=SHA):
    os.makedirs(os.path.join(root, "runs", "payload"))
    json.dump({"index": index, "count": count, "profile": "test", "profile_sha256": sha,
               "seeds": 3, "wall_seconds": 1.0, "experiments": {}},
              open(os.path.join(root, "shard.json"), "w"))
    for i, item in runs:
        json.dump({"experiment": "payload", "call": 0, "index": i, "item": item,
                   "profile_sha256": sha, "seeds": 3, "seconds": 0.1, "result": {}},
                  open(os.path.join(root, "runs", "payload", f"000-{i:06}.json"), "w"))


def run(*args):
    p = subprocess.run([sys.executable, TOOL, *args], capture_output=True, text=True)
    return p.returncode, p.stdout


# PD once (seed 0), DeLaN on seeds 0..2 in two shards.
ITEMS = [(0, '("two-link", "pd", 0)')] + [
    (1 + s, f'("two-link", "delan", {s})') for s in range(3)]


def built(tmp_path, first=ITEMS[:2], second=ITEMS[2:], sha=SHA):
    a, b = str(tmp_path / "shard-1"), str(tmp_path / "shard-2")
    store(a, 1, 2, first)
    store(b, 2, 2, second, sha)
    code, out = run("build", a, b)
    assert code == 0, out
    path = tmp_path / "manifest.json"
    path.write_text(out)
    return str(path), a, b


def test_a_complete_run_checks_and_its_files_match(tmp_path):
    m, a, b = built(tmp_path)
    assert len(json.load(open(m))["runs"]) == 4
    code, out = run("check", m, "--store", a, b)
    assert code == 0 and "4 runs, 2 shards: complete" in out, out


def test_a_missing_seed_and_a_changed_file_are_named(tmp_path):
    m, a, b = built(tmp_path, second=ITEMS[3:])
    code, out = run("check", m)
    assert code == 1, out
    assert "run indexes missing [2]" in out and "seeds [0, 2]" in out, out
    m, a, b = built(tmp_path / "x")
    with open(os.path.join(b, "runs", "payload", "000-000003.json"), "a") as f:
        f.write(" ")
    code, out = run("check", m, "--store", a, b)
    assert code == 1 and "SHA-256 differs" in out, out


def test_a_later_stage_repeating_the_items_is_its_own_configuration(tmp_path):
    a = str(tmp_path / "store")
    os.makedirs(os.path.join(a, "runs", "baselines"))
    for call in (0, 1):
        for s in range(3):
            json.dump({"experiment": "baselines", "call": call, "index": s,
                       "item": f'("delan", {s})', "profile_sha256": SHA, "seeds": 3,
                       "seconds": 0.1, "result": {}},
                      open(os.path.join(a, "runs", "baselines", f"{call:03}-{s:06}.json"), "w"))
    code, out = run("build", a)
    (tmp_path / "m.json").write_text(out)
    code, out = run("check", str(tmp_path / "m.json"), "--store", a)
    assert code == 0 and "6 runs, 0 shards: complete" in out, out


def test_runs_of_two_profiles_are_refused(tmp_path):
    m, _, _ = built(tmp_path, sha="cd" * 32)
    code, out = run("check", m)
    assert code == 1 and "runs of 2 profiles" in out, out


def test_a_benchmark_item_must_hold_every_seed(tmp_path):
    a = str(tmp_path / "store")
    os.makedirs(os.path.join(a, "runs", "benchmark"))
    for i, seeds in enumerate([[0, 1, 2], [0, 2]]):
        json.dump({"experiment": "benchmark", "call": 0, "index": i,
                   "item": f"Item {{ row: {i} }}", "profile_sha256": SHA, "seeds": 3,
                   "seconds": 0.1, "result": {"runs": [{"seed": s} for s in seeds]}},
                  open(os.path.join(a, "runs", "benchmark", f"000-{i:06}.json"), "w"))
    code, out = run("build", a)
    (tmp_path / "m.json").write_text(out)
    assert json.load(open(tmp_path / "m.json"))["runs"][0]["seeds_run"] == [0, 1, 2]
    code, out = run("check", str(tmp_path / "m.json"), "--store", a)
    assert code == 1, out
    assert "runs/benchmark/000-000001.json: seeds [0, 2], the profile asks 0..2" in out, out


def part(root, experiment, index_count=(1, 1)):
    """A --store of one experiment's runs (seeds 0..2 of one configuration)."""
    os.makedirs(os.path.join(root, "runs", experiment))
    json.dump({"index": index_count[0], "count": index_count[1], "profile": "test",
               "profile_sha256": SHA, "seeds": 3, "wall_seconds": 1.0, "experiments": {}},
              open(os.path.join(root, "shard.json"), "w"))
    for s in range(3):
        json.dump({"experiment": experiment, "call": 0, "index": s,
                   "item": f'("delan", {s})', "profile_sha256": SHA, "seeds": 3,
                   "seconds": 0.1, "result": {}},
                  open(os.path.join(root, "runs", experiment, f"000-{s:06}.json"), "w"))
    code, out = run("build", root)
    assert code == 0, out
    path = root + ".json"
    open(path, "w").write(out)
    return path


def test_parts_run_apart_merge_into_one_checkable_manifest(tmp_path):
    a = part(str(tmp_path / "day1"), "noise")
    b = part(str(tmp_path / "day2"), "payload")
    code, out = run("merge", a, b)
    assert code == 0, out
    (tmp_path / "m.json").write_text(out)
    m = json.load(open(tmp_path / "m.json"))
    assert [p["experiments"] for p in m["parts"]] == [["noise"], ["payload"]]
    code, out = run("check", str(tmp_path / "m.json"), "--store",
                    str(tmp_path / "day1"), str(tmp_path / "day2"))
    assert code == 0 and "6 runs, 2 shards: complete" in out, out


def test_merging_an_experiment_twice_is_refused(tmp_path):
    a = part(str(tmp_path / "day1"), "noise")
    b = part(str(tmp_path / "day2"), "noise")
    code, out = run("merge", a, b)
    assert code != 0


def test_a_part_with_an_incomplete_split_is_named(tmp_path):
    a = part(str(tmp_path / "day1"), "noise")
    b = part(str(tmp_path / "day2"), "payload", (1, 2))
    code, out = run("merge", a, b)
    (tmp_path / "m.json").write_text(out)
    code, out = run("check", str(tmp_path / "m.json"))
    assert code == 1 and "shards [1] of [2] (part payload): not one complete split" in out, out
