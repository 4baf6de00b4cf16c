"""experiments.report: our measured numbers beside the paper's (JAX only where an HCLM run's
settings are compared with its preset's)."""
import json

import pytest

from experiments import report


def _write(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def test_report_tables_from_runs_and_bench(tmp_path):
    runs = tmp_path / "runs"
    _write(runs / "cluttered-block-insertion-hclm" / "results.json",
           {"task": "cluttered-block-insertion", "method": "hclm", "test_success_rate": 0.61,
            "test_mean_episode_length": 4.25, "test_episodes": 100, "device": "gpu: H100",
            "wall_time_s": 600.0, "stopped_by_time_budget": True, "preset": "default",
            "scale": "paper", "pick_place_option": "bc two-stream runs/x (step 5)",
            "epochs": 3, "config": {"train": {"hrl": {"epochs": 20}}}})
    # A CPU-scale HCLM run with the oracle option: its own table, never beside the paper's.
    _write(runs / "cpu-hclm" / "results.json",
           {"task": "cluttered-block-insertion", "method": "hclm", "test_success_rate": 0.77,
            "test_mean_episode_length": 2.5, "test_episodes": 100, "device": "cpu: cpu (x1)",
            "preset": "cpu", "scale": "cpu", "pick_place_option": "oracle (task's oracle)",
            "clip_weights_used": False})
    _write(runs / "block-insertion-two-stream" / "results.json",
           {"task": "block-insertion", "method": "two-stream", "test_success_rate": 0.93,
            "test_mean_episode_length": 1.1, "test_episodes": 100, "device": "gpu: H100",
            "preset": "default", "scale": "paper", "clip_weights_used": True})
    _write(runs / "pponly.json",
           {"task": "cluttered-block-insertion", "trained_on": "block-insertion",
            "method": "two-stream", "success_rate": 0.4, "mean_length": 5.5, "episodes": 100,
            "device": "gpu: H100", "preset": "default", "scale": "paper"})
    _write(runs / "abl" / "results.json",
           {"task": "cluttered-stack-block-pyramid", "method": "hclm-no-tsus",
            "test_success_rate": 0.3, "test_mean_episode_length": 15.0, "test_episodes": 50,
            "device": "gpu: H100", "preset": "default", "scale": "paper"})
    _write(runs / "old" / "results.json",  # written before results carried a preset
           {"task": "block-insertion", "method": "transporter", "test_success_rate": 0.5,
            "test_mean_episode_length": 2.0, "test_episodes": 2, "device": "cpu"})
    _write(runs / "unrelated.json", {"hello": 1})
    bench = tmp_path / "bench.jsonl"
    bench.write_text(json.dumps({"what": "oracle", "task": "block-insertion", "success_rate": 1.0,
                                 "mean_episode_length": 1.0, "episodes": 100, "demos_per_s": 12.5,
                                 "device": "gpu: H100"}) + "\n"
                     + json.dumps({"what": "env", "device": "gpu: H100", "batch": 4096,
                                   "blocks": 12, "primitives_per_s": 1234.5,
                                   "heightmaps_per_s": 20000.0,
                                   "physics_steps_per_primitive": 276.0, "compile_s": 80.0,
                                   "peak_memory_mb": 9000.0}) + "\n"
                     + json.dumps({"what": "env", "batch": 8192, "error": "OOM"}) + "\n")
    out = tmp_path / "report.md"
    assert report.main(["--runs", str(runs), "--bench", str(bench), "--out", str(out)]) == 0
    text = out.read_text()
    lines = text.splitlines()
    # Paper and ours side by side in one row; the time-budget cut is said.
    hclm = [l for l in lines if l.startswith("| cluttered-block-insertion | HCLM |")]
    assert len(hclm) == 1 and "97 / 3.28" in hclm[0] and "61 / 4.25" in hclm[0]
    assert "time budget" in hclm[0] and "option bc" in hclm[0]
    assert "100, 3 of 20 epochs, gpu: H100" in hclm[0]  # a shortened run says so
    # CPU-scale and unlabelled rows: only in their own table, with preset, option and CLIP.
    paper_part, small_part = text.split("## Runs below paper scale")
    assert "77 / 2.50" not in paper_part and "cpu-hclm" not in paper_part
    assert "`" + str(runs / "old") not in paper_part
    cpu = [l for l in small_part.splitlines() if "cpu-hclm" in l]
    assert len(cpu) == 1 and cpu[0].startswith(
        "| cluttered-block-insertion | hclm | cpu | oracle | no | 77 | 2.50 |")
    old = [l for l in small_part.splitlines() if "`" in l and "old" in l]
    assert len(old) == 1 and "| unlabelled |" in old[0]
    pp = [l for l in lines if l.startswith("| cluttered-block-insertion | Pick&Place-only |")]
    assert len(pp) == 1 and "54 / 4.73" in pp[0] and "40 / 5.50" in pp[0]
    # Nothing measured: a dash, never a number of ours.
    rn = [l for l in lines if l.startswith("| cluttered-packing-boxes | RoManNet |")]
    assert rn == ["| cluttered-packing-boxes | RoManNet | 9 / 28.46 | - | |"]
    abl = [l for l in lines if l.startswith("| HCLM w/o TSUS |")]
    assert len(abl) == 1 and "52 / 14.28" in abl[0] and "30 / 15.00" in abl[0]
    assert ", option " in abl[0]  # bc or oracle: the paper-scale rows say which option
    bc = [l for l in lines if l.startswith("| block-insertion | two-stream |")]
    assert len(bc) == 1 and "| 100 | 93 |" in bc[0]
    assert any(l.startswith("| block-insertion | 100 | 100 | 1.00 | 100 | 12.5 |") for l in lines)
    assert any("| 4096 | 1234.5 | 20000 | 276 | - | 80 | 9000 |" in l for l in lines)
    assert "8192" not in text  # failed rows are left out


def test_report_errors(tmp_path, capsys):
    assert report.main(["--runs", str(tmp_path)]) == 1
    assert "no results.json" in capsys.readouterr().err
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not json\n")
    with pytest.raises(SystemExit, match="not a JSON-lines file"):
        report.main(["--bench", str(bad)])


def test_report_generalization_table_places_cpu_rows_apart(tmp_path):
    """Paper Table III: evaluations at 6..16 grey cubes of a policy trained with 6; CPU-scale
    rows only in their own table; a count never measured is a dash."""
    runs = tmp_path / "runs"
    labels = {"preset": "cpu", "scale": "cpu", "pick_place_option_kind": "bc",
              "clip_weights_used": False}
    _write(runs / "hclm" / "results.json",  # the training run's own test: 6 cubes
           {"task": "cluttered-place-red-in-green", "method": "hclm", "test_success_rate": 0.62,
            "test_mean_episode_length": 6.38, "test_episodes": 100, "device": "cpu",
            "pick_place_option": "bc two-stream x (step 500)", **labels})
    for n, rate in ((8, 0.55), (16, 0.31)):  # hrl_eval.evaluate_run's JSON
        _write(runs / "hclm" / f"evaluate-clutter{n}.json",
               {"task": "cluttered-place-red-in-green", "trained_on": "cluttered-place-red-in-green",
                "method": "hclm", "n_additional": n, "epoch": 3, "success_rate": rate,
                "mean_episode_length": 7.0, "episodes": 100, "device": "cpu", **labels})
    _write(runs / "option" / "evaluate-clutter10.json",  # Pick&Place-only at 10 cubes
           {"task": "cluttered-place-red-in-green", "trained_on": "place-red-in-green",
            "method": "two-stream", "policy": "option", "n_additional": 10, "success_rate": 0.2,
            "mean_length": 8.5, "episodes": 100, "device": "cpu", **labels})
    _write(runs / "paper-hclm" / "results.json",  # paper scale, 6 cubes only: no Table III row
           {"task": "cluttered-stack-block-pyramid", "method": "hclm", "test_success_rate": 0.5,
            "test_mean_episode_length": 12.0, "test_episodes": 100, "device": "gpu",
            "preset": "default", "scale": "paper"})
    out = tmp_path / "report.md"
    assert report.main(["--runs", str(runs), "--out", str(out)]) == 0
    text = out.read_text()
    paper_part, small_part = text.split("## Runs below paper scale")
    gen_paper = paper_part.split("(paper Table III)")[1].split("## ")[0]
    assert ("| cluttered-stack-block-pyramid | HCLM | paper | 87 | 83 | 81 | 76 | 76 | 70 |"
            in gen_paper)
    assert "| ours |" not in gen_paper and "62" not in gen_paper
    gen_cpu = small_part.split("## Generalization to more grey cubes below paper scale")[1]
    rows = [l for l in gen_cpu.splitlines() if l.startswith("| cluttered-place-red-in-green")]
    assert rows == [
        "| cluttered-place-red-in-green | HCLM | cpu, option bc, CLIP no | 62 | 55 | - | - | - | 31 |",
        "| cluttered-place-red-in-green | Pick&Place-only | cpu, option bc, CLIP no | - | - | 20 | - | - | - |"]


def test_report_keeps_pile_layout_rows_apart_and_labelled(tmp_path):
    """Runs and evaluations on the pile layout (an HCLM run's ``task_settings``, evaluate's
    ``--set``) are their own generalization rows, labelled, never merged with column-drop rows
    of the same method and labels; a task setting of the cube count is read as the count."""
    runs = tmp_path / "runs"
    task = "cluttered-place-red-in-green"
    labels = {"preset": "cpu", "scale": "cpu", "pick_place_option_kind": "bc",
              "clip_weights_used": False}
    pile = ["task.clutter.layout=pile"]
    _write(runs / "hclm-pile" / "results.json",  # with its Pick&Place-only comparison
           {"task": task, "method": "hclm", "test_success_rate": 0.5, "task_settings": pile,
            "test_mean_episode_length": 6.0, "test_episodes": 100, "device": "cpu",
            "pick_place_option": "bc two-stream x (step 500)",
            "pick_place_only_success_rate": 0.58, "pick_place_only_mean_episode_length": 7.0,
            **labels})
    _write(runs / "hclm-pile" / "evaluate-clutter16.json",  # evaluate_run: the run's settings
           {"task": task, "trained_on": task, "method": "hclm", "n_additional": 16,
            "task_settings": pile, "epoch": 3, "success_rate": 0.25, "mean_episode_length": 8.0,
            "episodes": 100, "device": "cpu", **labels})
    _write(runs / "hclm" / "evaluate-clutter16.json",  # the column drop, same labels
           {"task": task, "trained_on": task, "method": "hclm", "n_additional": 16, "epoch": 3,
            "success_rate": 0.65, "mean_episode_length": 6.0, "episodes": 100, "device": "cpu",
            **labels})
    _write(runs / "option" / "evaluate-pile12.json",  # Pick&Place-only, --set only
           {"task": task, "trained_on": "place-red-in-green", "method": "two-stream",
            "policy": "option", "n_additional": None,
            "settings": ["task.clutter.layout=pile", "task.clutter.n_additional=12"],
            "success_rate": 0.3, "mean_length": 8.5, "episodes": 100, "device": "cpu", **labels})
    gpu = "gpu: NVIDIA H200 (x1)"  # a RoManNet run's evaluations (romannet_train.evaluate_run)
    for k, rate in ((6, 0.0), (10, 0.0)):
        _write(runs / "romannet-pile" / f"evaluate-clutter{k}.json",
               {"task": task, "trained_on": task, "method": "romannet", "n_additional": k,
                "task_settings": pile, "epoch": 1, "success_rate": rate,
                "mean_episode_length": 11.7, "episodes": 100, "device": gpu,
                **labels, "pick_place_option_kind": "rl"})
    out = tmp_path / "report.md"
    assert report.main(["--runs", str(runs), "--out", str(out)]) == 0
    gen_cpu = out.read_text().split("## Generalization to more grey cubes below paper scale")[1]
    rows = [l for l in gen_cpu.splitlines() if l.startswith(f"| {task}")]
    assert rows == [
        f"| {task} | HCLM | cpu, option bc, CLIP no | - | - | - | - | - | 65 |",
        f"| {task} | HCLM | cpu, option bc, CLIP no, pile layout | 50 | - | - | - | - | 25 |",
        f"| {task} | Pick&Place-only | cpu, option bc, CLIP no, pile layout | 58 | - | - | 30 | - | - |",
        f"| {task} | RoManNet | cpu, option rl, CLIP no, pile layout, on {gpu} | 0 | - | 0 | - | - | - |"]
    assert "pile layout" in gen_cpu.split("|")[0]  # the table's note says what the label means


def test_report_prints_mean_and_std_of_a_several_seed_bc_run(tmp_path):
    """A ``--seeds`` BC run (results.json with ``per_seed``) shows mean ± std over its seeds."""
    runs = tmp_path / "runs"
    _write(runs / "bi-seeds" / "results.json",
           {"task": "block-insertion", "method": "transporter", "test_success_rate": 0.8,
            "test_mean_episode_length": 1.2, "test_episodes": 100, "device": "cpu: cpu (x1)",
            "preset": "cpu", "scale": "cpu", "seeds": [0, 1, 2],
            "per_seed": [{"seed": 0, "test_success_rate": 0.7}, {"seed": 1, "test_success_rate": 0.8},
                         {"seed": 2, "test_success_rate": 0.9}],
            "test_success_rate_mean": 0.8, "test_success_rate_std": 0.0816})
    _write(runs / "bi-one" / "results.json",
           {"task": "block-insertion", "method": "two-stream", "test_success_rate": 0.99,
            "test_mean_episode_length": 1.0, "test_episodes": 100, "device": "cpu: cpu (x1)",
            "preset": "cpu", "scale": "cpu"})
    out = tmp_path / "report.md"
    assert report.main(["--runs", str(runs), "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    several = [l for l in lines if l.startswith("| block-insertion | transporter |")]
    one = [l for l in lines if l.startswith("| block-insertion | two-stream |")]
    assert len(several) == 1 and "| 80 ± 8 (3 seeds) |" in several[0]
    assert len(one) == 1 and "| 99 |" in one[0] and "±" not in one[0]


def test_report_ablation_table_below_paper_scale(tmp_path):
    """Paper Table IV at CPU scale: HCLM and its ablations of one task and label group in a
    table of their own, the paper's numbers beside for reference, dashes where not run; no
    CPU row in the paper-scale ablation table; each row says how many epochs trained (of how
    many planned, when a time budget cut it)."""
    runs = tmp_path / "runs"
    labels = {"preset": "cpu", "scale": "cpu", "clip_weights_used": False,
              "pick_place_option": "bc two-stream x (step 500)", "device": "cpu",
              "task": "cluttered-place-red-in-green", "test_episodes": 100}
    trained = {"hclm": {"epochs": 2, "config": {"train": {"hrl": {"epochs": 6}}}},
               "hclm-no-seq": {"epochs": 2, "config": {"train": {"hrl": {"epochs": 2}}}}}
    for method, rate, length in (("hclm", 0.6, 6.5), ("hclm-no-seq", 0.45, 7.25)):
        _write(runs / method / "results.json",
               {"method": method, "test_success_rate": rate,
                "test_mean_episode_length": length, **labels, **trained[method]})
    out = tmp_path / "report.md"
    assert report.main(["--runs", str(runs), "--out", str(out)]) == 0
    text = out.read_text()
    paper_part, small_part = text.split("## Runs below paper scale")
    assert "45 / 7.25" not in paper_part
    part = small_part.split("## Ablations below paper scale")[1].split("## ")[0]
    rows = [l for l in part.splitlines() if l.startswith("| cluttered-place-red-in-green")]
    head = "| cluttered-place-red-in-green | cpu, option bc, CLIP no |"
    assert rows[0] == f"{head} HCLM with original Transporter | 71 / 12.87 | - | |"
    assert f"{head} HCLM w/o SEQ | 79 / 11.98 | 45 / 7.25 | 100, 2 epochs, cpu, `{runs / 'hclm-no-seq' / 'results.json'}` |" in rows
    assert f"{head} HCLM | 87 / 10.95 | 60 / 6.50 | 100, 2 of 6 epochs, cpu, `{runs / 'hclm' / 'results.json'}` |" in rows
    assert len(rows) == 5


def test_an_hclm_run_with_train_hrl_overrides_is_labelled_and_kept_out_of_the_hclm_row(tmp_path):
    """A run whose ``train.hrl`` differs from its preset's (``--set train.hrl.updates_per_step
    =0.8``) is listed with what differs and never stands in Table IV's HCLM row; fields that do
    not change results (push maps, chunks) and the epochs (their own cell) are not counted."""
    from hclm_jax.training import checkpoints, hrl_train

    hrl = checkpoints.to_jsonable(hrl_train.preset_config("cpu").hrl)
    runs = tmp_path / "runs"
    labels = {"preset": "cpu", "scale": "cpu", "clip_weights_used": False, "epochs": 2,
              "pick_place_option": "bc two-stream x (step 500)", "device": "cpu",
              "task": "cluttered-place-red-in-green", "test_episodes": 100, "method": "hclm"}
    plain = {**hrl, "push_maps": "batch", "act_chunk": 7, "epochs": 2}
    fewer = {**hrl, "updates_per_step": 0.8, "replay": {**hrl["replay"], "batch_size": 16}}
    no_seq = {**hrl, "use_seq": False}
    for name, cfg, rate in (("plain", plain, 0.6), ("fewer", fewer, 0.63), ("hclm-no-seq", no_seq, 0.5)):
        _write(runs / name / "results.json",
               {**labels, "test_success_rate": rate, "test_mean_episode_length": 6.0,
                "config": {"train": {"hrl": cfg}}, "method": name if name.startswith("hclm") else "hclm"})
    assert report.hrl_overrides({**labels, "config": {"train": {"hrl": plain}}}) == []
    assert report.hrl_overrides({**labels, "config": {"train": {"hrl": fewer}}}) == [
        "replay.batch_size=16", "updates_per_step=0.8"]
    assert report.hrl_overrides({**labels, "method": "two-stream", "config": {"train": {"hrl": fewer}}}) == []
    # a default-preset run is compared with its own task's preset: 0.11 updates per world-step
    # is the long-horizon tasks' default, an override on a short task
    default = checkpoints.to_jsonable(hrl_train.preset_config(
        "default", task="cluttered-block-stacking").hrl)
    at_default = {**labels, "preset": "default", "config": {"train": {"hrl": default}}}
    assert report.hrl_overrides({**at_default, "task": "cluttered-block-stacking"}) == []
    assert report.hrl_overrides({**at_default, "task": "cluttered-block-insertion"}) == [
        "updates_per_step=0.11"]
    out = tmp_path / "report.md"
    assert report.main(["--runs", str(runs), "--out", str(out)]) == 0
    text = out.read_text()
    ablations = text.split("## Ablations below paper scale")[1].split("## ")[0]
    hclm_rows = [l for l in ablations.splitlines() if "| HCLM |" in l]
    assert len(hclm_rows) == 1 and "60 / 6.00" in hclm_rows[0]
    assert "63 / 6.00" not in ablations
    assert any("| HCLM w/o SEQ |" in l and "50 / 6.00" in l for l in ablations.splitlines())
    assert "| hclm [replay.batch_size=16, updates_per_step=0.8] |" in text
