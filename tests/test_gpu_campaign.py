"""experiments/gpu_campaign.sh, dry-run on CPU (issue 12 item 6), small preset.

In CI: with no time left every job is skipped and the script still ends; with a tiny deadline
(90 s) the first job runs under that limit (killed at it if it takes longer), every later one
is skipped, and the script still ends in time. Behind ``slow`` (27 min on the shared 2-core
CPU): every job of the campaign runs with its smallest settings, one process at a time, and
leaves its small result files.
"""
import json
import os
import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
JOBS = ("bench_train", "bench_env", "bc", "hclm", "pp_random_push", "bc_transporter")


def _run(out, deadline, dry="1", timeout=1800, **extra_env):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT),
           "CAMPAIGN_WORK": str(out / "work"), **extra_env}
    return subprocess.run(["bash", str(ROOT / "experiments" / "gpu_campaign.sh"), str(out),
                           str(deadline), "small", dry], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_no_time_left_skips_every_job_and_still_ends(tmp_path):
    out = _run(tmp_path / "c", 0)
    assert out.returncode == 0, out.stderr
    log = (tmp_path / "c" / "campaign.log").read_text()
    for name in ("bench_train", "bench_env", "bc", "bc_transporter"):
        assert re.search(rf"skip {name}: -?\d+ s left", log), log
    assert "skip hclm and pp_random_push: no BC option" in log
    assert (tmp_path / "c" / "DONE").exists()


def test_campaign_jobs_picks_the_jobs_and_refuses_unknown_names(tmp_path):
    out = _run(tmp_path / "c", 0, CAMPAIGN_JOBS="bc,bc_transporter")
    assert out.returncode == 0, out.stderr
    log = (tmp_path / "c" / "campaign.log").read_text()
    for name in ("bench_train", "bench_env"):
        assert f"skip {name}: not in CAMPAIGN_JOBS" in log, log
    assert re.search(r"skip bc: -?\d+ s left", log) and re.search(r"skip bc_transporter: -?\d+ s left", log)
    bad = _run(tmp_path / "d", 0, CAMPAIGN_JOBS="bc,hcml")
    assert bad.returncode == 2 and "unknown job 'hcml'" in bad.stderr


def test_tiny_deadline_kills_the_job_at_its_limit_skips_the_rest_and_ends(tmp_path):
    deadline = 90
    out = _run(tmp_path / "c", deadline, timeout=600)
    assert out.returncode == 0, out.stderr
    log = (tmp_path / "c" / "campaign.log").read_text()
    events = re.findall(r"\[(\d+) s\] (start|end|skip) (\w+)(?: \(limit (\d+) s\)| rc=(\d+))?", log)
    # bench_train starts first, under at most the deadline; it compiles for about 150 s here, so
    # it is killed at its limit (rc 124; 137 when it did not end within the kill's 10 s grace
    # after the TERM, as a BC job on this loaded CPU did in session 31), or ends by itself on
    # a faster machine (rc 0).
    assert events[0][1:3] == ("start", "bench_train") and int(events[0][3]) <= deadline, log
    for i, (t, kind, name, limit, rc) in enumerate(events):
        if kind == "start":  # one job at a time, each inside what was left of the deadline
            assert events[i + 1][1:3] == ("end", name), log
            assert int(t) + int(limit) <= deadline + 1, log  # (+1: the log line's second)
        if kind == "end":
            assert rc in ("0", "124", "137"), log
    assert {e[2] for e in events} == {"bench_train", "bench_env", "bc", "hclm", "bc_transporter"}
    assert "skip bc_transporter" in log  # nothing is left for the last job
    (end,) = re.findall(r"\[(\d+) s\] all jobs ended", log)
    assert int(end) <= deadline + 15  # the kill's grace period (10 s) and the skips
    assert (tmp_path / "c" / "DONE").exists()


@pytest.mark.slow
def test_dry_run_runs_every_job_one_at_a_time(tmp_path):
    out_dir = tmp_path / "c"
    out = _run(out_dir, 1700)
    assert out.returncode == 0, out.stderr
    log = (out_dir / "campaign.log").read_text()
    # Every job started and ended with rc=0, in order, never two at once.
    events = re.findall(r"\] (start|end) (\w+)(?: \(limit \d+ s\)|(?: rc=(\d+)))", log)
    assert [(e[0], e[1]) for e in events] == [(k, j) for j in JOBS for k in ("start", "end")], log
    assert all(rc == "0" for kind, _, rc in events if kind == "end"), log
    # The small result files, not checkpoints or demo data.
    rows = [json.loads(x) for x in (out_dir / "bench_train.jsonl").read_text().splitlines()]
    assert rows and "gflop" in rows[0]
    assert (out_dir / "bench_env.jsonl").read_text().strip()
    for run in ("bc-two-stream-block-insertion", "hclm-cluttered-block-insertion",
                "bc-transporter-block-insertion"):
        results = json.loads((out_dir / "runs" / run / "results.json").read_text())
        assert results["preset"] == "small" and "test_success_rate" in results
        assert (out_dir / "runs" / run / "metrics.jsonl").exists()
    pp = json.loads((out_dir / "runs" / "pp-random-push-cluttered-block-insertion.json").read_text())
    assert pp["episodes"] == 1
    assert not list((out_dir / "runs").rglob("checkpoints"))
    assert (out_dir / "DONE").exists()
