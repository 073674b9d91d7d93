"""Scale-out and sharing of the data side: Ray executor == local executor row for row, resume after
SIGKILL, corrupted shards regenerated, the DVC remote round trip, and bad input through the CLI.

One uninterrupted local run (n=12, shard_size=3) is the reference for everything; Ray is started once
for the module (its startup is the slow part)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipeline.data.dataset import dir_lock, finalize_dataset, foreign_shards, shard_problem
from pipeline.data.generate import generate
from pipeline.data.stages import DataGenError, DataParams
from pipeline.shards import sha256_file, shard_name, verify_shard

P = DataParams(seed=11, n_tasks=12, shard_size=3, workers=2)
TIMING = {"plan_time_s"}  # wall-clock columns: the only ones allowed to differ between runs
CLI = [sys.executable, "-m", "pipeline.cli"]
_AUTH_MODE_AT_IMPORT = os.environ.get("RAY_AUTH_MODE")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference") / "ds"
    return out, generate(P, out, progress=False)


@pytest.fixture(scope="module")
def ray_dataset(tmp_path_factory):
    pytest.importorskip("ray")
    out = tmp_path_factory.mktemp("ray") / "ds"
    return out, generate(replace(P, executor="ray", workers=2), out, progress=False)


def assert_same_dataset(a: Path, ma: dict, b: Path, mb: dict) -> None:
    """Same shards with the same rows, every column equal but the timing ones; same manifest."""
    for key in ("rows", "attempted", "rejects", "label_kg", "label_histogram", "method", "format"):
        assert ma[key] == mb[key], key
    assert [(e["name"], e["rows"]) for e in ma["shards"]] == [(e["name"], e["rows"]) for e in mb["shards"]]
    skip = ("workers", "executor", "ray_address")
    assert {k: v for k, v in ma["params"].items() if k not in skip} == \
        {k: v for k, v in mb["params"].items() if k not in skip}
    for entry in ma["shards"]:
        ta, tb = pq.read_table(a / entry["name"]), pq.read_table(b / entry["name"])
        assert ta.schema == tb.schema and ta.num_rows == tb.num_rows
        for col in ta.column_names:
            if col not in TIMING:
                assert ta.column(col).equals(tb.column(col)), (entry["name"], col)
        for i in range(ta.num_rows):  # row by row, as Python values
            ra, rb = ({k: v for k, v in t.slice(i, 1).to_pylist()[0].items() if k not in TIMING} for t in (ta, tb))
            assert ra == rb, (entry["name"], i)


# ---------------------------------------------------------------- 1. Ray == local

def test_ray_executor_gives_the_local_dataset_row_for_row(reference, ray_dataset):
    (ref, mref), (out, mray) = reference, ray_dataset
    assert mref["rows"] >= 8, mref  # most of the 12 tasks give a valid trajectory
    assert mray["params"]["executor"] == "ray"
    assert_same_dataset(ref, mref, out, mray)


def test_ray_run_shuts_ray_down_and_leaves_the_environment_as_it_was(ray_dataset):
    import ray

    assert not ray.is_initialized()
    assert os.environ.get("RAY_AUTH_MODE") == _AUTH_MODE_AT_IMPORT  # ray.init sets it for a local instance


# ---------------------------------------------------------------- 2. resumable and atomic

def _write_params(path: Path, **data) -> Path:
    path.write_text("data:\n" + "".join(f"  {k}: {json.dumps(v)}\n" for k, v in data.items()))
    return path


def test_sigkill_mid_run_then_same_command_gives_the_uninterrupted_dataset(reference, tmp_path):
    ref, mref = reference
    params = _write_params(tmp_path / "params.yaml", seed=P.seed, shard_size=P.shard_size, workers=1)
    out = tmp_path / "ds"
    cmd = CLI + ["datagen", "--n", str(P.n_tasks), "--params", str(params), "--out", str(out)]
    with open(tmp_path / "first.log", "wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            deadline = time.monotonic() + 150
            while not list(out.glob("shard-*.json")):
                assert proc.poll() is None, (tmp_path / "first.log").read_text()
                assert time.monotonic() < deadline, "no shard completed in time"
                time.sleep(0.02)
        finally:
            os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its worker process
            proc.wait()
    done = sorted(f.name for f in out.glob("shard-*.json"))
    assert 1 <= len(done) < P.n_shards, done  # really killed in the middle
    assert not (out / "manifest.json").exists()  # never a manifest for an incomplete dataset
    # what else a killed run may leave: a temporary file, a stale manifest from an earlier run
    (out / ".shard-00003.parquet.k1ll3d.tmp").write_bytes(b"PAR1 half written")
    (out / "manifest.json").write_text(json.dumps({"format": "supernominal-dataset/1", "rows": 999, "shards": []}))

    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert not list(out.glob(".*.tmp"))
    manifest = json.loads((out / "manifest.json").read_text())
    assert_same_dataset(ref, mref, out, manifest)
    for entry in manifest["shards"]:
        assert verify_shard(out / entry["name"], entry) == ""


def test_corrupted_and_truncated_shards_are_detected_and_regenerated(reference, tmp_path):
    ref, mref = reference
    out = tmp_path / "ds"
    shutil.copytree(ref, out)
    s1, s2 = out / shard_name(1), out / shard_name(2)
    data = bytearray(s1.read_bytes())
    data[len(data) // 2] ^= 0x01  # one flipped bit, same length
    s1.write_bytes(bytes(data))
    s2.write_bytes(s2.read_bytes()[:-100])  # truncated
    rec0 = out / shard_name(0).replace(".parquet", ".json")
    rec0.write_text(json.dumps(dict(json.loads(rec0.read_text()), rows=99)))  # record and file disagree
    (out / shard_name(3).replace(".parquet", ".json")).write_text('{"name": "shard-00003.par')  # torn record
    assert shard_problem(out, 1, P) == "checksum mismatch"
    assert shard_problem(out, 2, P) == "checksum mismatch"
    assert shard_problem(out, 0, P).startswith("row count") and shard_problem(out, 0, P).endswith("!= 99")
    assert shard_problem(out, 3, P).startswith("unreadable record")
    # never silently read: the manifest writer and the training loader refuse
    with pytest.raises(DataGenError, match="shard-00000"):
        finalize_dataset(P, out)
    from pipeline.diffusion.data import DatasetError, load_arrays

    with pytest.raises(DatasetError, match="checksum"):
        load_arrays(out)

    manifest = generate(P, out, progress=False)
    assert_same_dataset(ref, mref, out, manifest)


def test_shards_of_other_parameters_are_never_overwritten(reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "ds"
    shutil.copytree(ref, out)
    before = {f.name: sha256_file(f) for f in out.iterdir()}
    with pytest.raises(DataGenError, match=r"shard-00000.json \(seed 11 != 12\)"):
        generate(replace(P, seed=12), out, progress=False)
    with pytest.raises(DataGenError, match=r"shard-00002.parquet \(beyond the 2 shards of --n 6\)"):
        generate(replace(P, n_tasks=6), out, progress=False)
    assert {f.name: sha256_file(f) for f in out.iterdir()} == before
    # a different --n only moves the end of the last shard: that one is regenerated, not refused
    p11 = replace(P, n_tasks=11)
    assert foreign_shards(out, p11) == [] and shard_problem(out, 3, p11) == "generated with other parameters"
    assert shard_problem(out, 2, p11) == ""


def test_records_of_the_older_format_are_adopted_when_the_manifest_vouches_for_them(reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "ds"
    shutil.copytree(ref, out)
    for rec in out.glob("shard-*.json"):  # as written before records carried their parameters
        rec.write_text(json.dumps({k: v for k, v in json.loads(rec.read_text()).items() if k != "job"}))
    assert shard_problem(out, 0, P) == "generated with other parameters"
    shas = {f.name: sha256_file(f) for f in out.glob("shard-*.parquet")}
    generate(P, out, progress=False)  # nothing to generate: every shard adopted
    assert {f.name: sha256_file(f) for f in out.glob("shard-*.parquet")} == shas
    assert all(shard_problem(out, s, P) == "" for s in range(P.n_shards))


def test_a_second_writer_on_the_same_folder_is_refused(reference, tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    fd = dir_lock(out)
    try:
        with pytest.raises(DataGenError, match="another"):
            generate(P, out, progress=False)
    finally:
        os.close(fd)


# ---------------------------------------------------------------- 3. sharing through a DVC remote

def _sh(args, cwd, env):
    res = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, f"{args}: {res.stdout}\n{res.stderr}"
    return res


def test_dvc_push_then_pull_in_a_fresh_clone_restores_identical_shards(reference, tmp_path):
    pytest.importorskip("dvc")
    if shutil.which("git") is None:
        pytest.skip("git not installed")
    ref, _ = reference
    env = dict(os.environ, DVC_NO_ANALYTICS="1", GIT_TERMINAL_PROMPT="0", DVC_SITE_CACHE_DIR=str(tmp_path / "site"),
               DVC_GLOBAL_CONFIG_DIR=str(tmp_path / "dvc-global"), GIT_AUTHOR_NAME="t", GIT_AUTHOR_EMAIL="t@example.com",
               GIT_COMMITTER_NAME="t", GIT_COMMITTER_EMAIL="t@example.com")
    dvc = [sys.executable, "-m", "dvc"]
    repo, remote, clone = tmp_path / "repo", tmp_path / "remote", tmp_path / "clone"
    repo.mkdir()
    _sh(["git", "init", "-q"], repo, env)
    _sh(dvc + ["init", "-q"], repo, env)
    shutil.copytree(ref, repo / "datasets" / "panda-tabletop")
    _sh(dvc + ["add", "-q", "datasets/panda-tabletop"], repo, env)
    _sh(dvc + ["remote", "add", "-d", "local", str(remote)], repo, env)
    _sh(["git", "add", "-A"], repo, env)
    _sh(["git", "commit", "-q", "-m", "dataset"], repo, env)
    _sh(dvc + ["push", "-q"], repo, env)

    _sh(["git", "clone", "-q", str(repo), str(clone)], tmp_path, env)
    assert not (clone / "datasets" / "panda-tabletop").exists()  # git carries only the .dvc pointer
    _sh(dvc + ["pull", "-q"], clone, env)
    got = clone / "datasets" / "panda-tabletop"
    want = {f.name: sha256_file(f) for f in ref.iterdir() if f.is_file()}
    assert {f.name: sha256_file(f) for f in got.iterdir() if f.is_file()} == want
    manifest = json.loads((got / "manifest.json").read_text())
    for entry in manifest["shards"]:
        assert verify_shard(got / entry["name"], entry) == ""


# ---------------------------------------------------------------- 4. bad input through the CLI

def _cli(tmp_path, *args, timeout=60):
    t0 = time.monotonic()
    res = subprocess.run(CLI + list(args), capture_output=True, text=True, timeout=timeout, cwd=tmp_path)
    return res, time.monotonic() - t0


@pytest.fixture
def good_params(tmp_path):
    return _write_params(tmp_path / "params.yaml", seed=1, shard_size=3, workers=1)


@pytest.mark.parametrize("extra, params_doc, expect", [
    (["--n", "-1"], None, "n_tasks (--n) must be an integer >= 1"),
    (["--n", "3", "--workers", "0"], None, "workers (--workers)"),
    (["--n", "3", "--executor", "slurm"], None, "invalid choice: 'slurm'"),
    (["--n", "3"], {"executor": "slurm"}, "executor (--executor) must be 'local' or 'ray'"),
    (["--n", "3"], {"bogus_key": 1}, "unknown key(s) ['bogus_key']"),
    (["--n", "3"], {"shard_size": "many"}, "shard_size must be an integer, got str 'many'"),
    (["--n", "3"], {"limit_scale_min": True}, "limit_scale_min must be a number, got bool"),
    (["--n", "3"], {"seed": 1.5}, "seed (--seed) must be an integer, got float"),
    (["--n", "3", "--address", "127.0.0.1:6379"], None, "pass --executor ray"),
    (["--n", "3", "--executor", "ray", "--address", "not-an-address"], None, "is not auto, HOST:PORT"),
])
def test_bad_datagen_input_fails_with_a_message_and_writes_nothing(tmp_path, good_params, extra, params_doc, expect,
                                                                  monkeypatch, capsys):
    """Through the CLI's entry point in this process (the installed command's own process is tested
    below): an exception escaping `main` fails the test as a traceback would."""
    from pipeline.cli import main

    params = good_params if params_doc is None else _write_params(tmp_path / "bad.yaml", **params_doc)
    out = tmp_path / "out"
    monkeypatch.chdir(tmp_path)
    try:
        code = main(["datagen", *extra, "--params", str(params), "--out", str(out)])
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    assert code != 0
    stderr = capsys.readouterr().err
    assert expect in stderr, stderr
    assert not out.exists()


def test_missing_params_file(tmp_path):
    res, _ = _cli(tmp_path, "datagen", "--n", "3", "--params", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o"))
    assert res.returncode != 0 and "nope.yaml: not found" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "o").exists()


def test_out_that_is_a_file(tmp_path, good_params):
    (tmp_path / "o").write_text("keep me")
    res, _ = _cli(tmp_path, "datagen", "--n", "3", "--params", str(good_params), "--out", str(tmp_path / "o"))
    assert res.returncode != 0 and "not a folder" in res.stderr and "Traceback" not in res.stderr
    assert (tmp_path / "o").read_text() == "keep me"


def test_unreachable_ray_address_fails_fast(tmp_path, good_params):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    res, seconds = _cli(tmp_path, "datagen", "--n", "3", "--executor", "ray", "--address", "127.0.0.1:1",
                        "--params", str(good_params), "--out", str(out))
    assert res.returncode != 0
    assert "cannot reach Ray at 127.0.0.1:1" in res.stderr and "refused" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    assert seconds < 30
    assert not out.exists()  # checked before --out is created


def test_params_type_errors_name_the_key():
    with pytest.raises(DataGenError, match=r"n_tasks \(--n\) must be an integer"):
        DataParams.from_dict({"n_tasks": "12"})
    with pytest.raises(DataGenError, match="clearance_m must be finite"):
        DataParams.from_dict({"clearance_m": float("nan")})
    with pytest.raises(DataGenError, match="ray_address"):
        DataParams.from_dict({"executor": "ray", "ray_address": 6379})
    with pytest.raises(DataGenError, match="must be a mapping"):
        DataParams.from_dict(["n_tasks", 3])
    p = DataParams.from_dict({"limit_scale_max": 1, "executor": "ray", "ray_address": "ray://head:10001"})
    assert isinstance(p.limit_scale_max, float) and asdict(p)["limit_scale_max"] == 1.0
