"""Our measured numbers beside the paper's PyBullet numbers, as Markdown.

    python -m experiments.report [--runs DIR ...] [--bench FILE ...] [--out FILE]

Reads every ``results.json`` of ``python -m experiments.train`` and every JSON written by
``python -m experiments.evaluate`` under the ``--runs`` directories (default ``runs``), and the
JSON lines of ``python -m experiments.bench --out`` given with ``--bench``, and prints (or writes
to ``--out``) these tables:

- HCLM and baselines on the cluttered tasks (paper Table II: success %, mean episode length);
  ours: ``hclm`` runs, and Pick&Place-only = a clean task's BC option evaluated on its
  cluttered task;
- the ablations (paper Table IV);
- generalization to 6..16 grey cubes (paper Table III): evaluations with
  ``experiments.evaluate --n-additional K`` of policies trained with 6;
- pick&place options by BC on the clean tasks (Transporter paper, 100 demos): transporter,
  two-stream and romannet-bc (RoManNet-demo's GR-ConvNets) runs, each row its own method;
- oracle success per task (Ravens' oracles);
- simulator throughput (``--what env`` rows);

and, in their own section, every run at CPU scale (``--preset cpu``), smoke scale (``small``) or
without a preset label: these are never put beside the paper's numbers. Every row names the
preset, the pick&place option (a BC checkpoint or the scripted oracle) and whether CLIP weights
were used.

Only measured numbers appear in our columns; a dash where nothing was measured. Exit code 1 if
nothing was found.
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

from hclm_jax.training import metrics

# Paper (HCLM, Table II): (success %, mean episode length) per method and cluttered task.
PAPER_TABLE_II = {
    "pp-only": {"cluttered-block-insertion": (54, 4.73), "cluttered-place-red-in-green": (42, 8.16),
                "cluttered-align-box-corner": (64, 4.49), "cluttered-stack-block-pyramid": (19, 18.02),
                "cluttered-block-stacking": (31, 16.07), "cluttered-packing-boxes": (43, 19.37)},
    "pp-random-push": {"cluttered-block-insertion": (36, 5.42),
                       "cluttered-place-red-in-green": (42, 9.54),
                       "cluttered-align-box-corner": (51, 6.24),
                       "cluttered-stack-block-pyramid": (21, 18.80),
                       "cluttered-block-stacking": (26, 18.44), "cluttered-packing-boxes": (35, 23.26)},
    "romannet": {"cluttered-block-insertion": (5, 6.70), "cluttered-place-red-in-green": (71, 7.29),
                 "cluttered-align-box-corner": (0, 7.26), "cluttered-stack-block-pyramid": (0, 18.69),
                 "cluttered-block-stacking": (0, 17.75), "cluttered-packing-boxes": (9, 28.46)},
    "romannet-demo": {"cluttered-block-insertion": (56, 3.39),
                      "cluttered-place-red-in-green": (90, 5.12),
                      "cluttered-align-box-corner": (89, 4.08),
                      "cluttered-stack-block-pyramid": (24, 17.50),
                      "cluttered-block-stacking": (31, 17.19), "cluttered-packing-boxes": (63, 12.34)},
    "hclm": {"cluttered-block-insertion": (97, 3.28), "cluttered-place-red-in-green": (97, 3.13),
             "cluttered-align-box-corner": (95, 4.52), "cluttered-stack-block-pyramid": (87, 10.95),
             "cluttered-block-stacking": (91, 8.80), "cluttered-packing-boxes": (77, 16.31)},
}
# Paper Table IV (cluttered-stack-block-pyramid): ablations, (success %, mean episode length).
PAPER_TABLE_IV = {"hclm-original-transporter": (71, 12.87), "hclm-no-hierarchy": (0, 20.0),
                  "hclm-no-tsus": (52, 14.28), "hclm-no-seq": (79, 11.98), "hclm": (87, 10.95)}
ABLATION_NAMES = {"hclm-original-transporter": "HCLM with original Transporter",
                  "hclm-no-hierarchy": "HCLM w/o hierarchical policy",
                  "hclm-no-tsus": "HCLM w/o TSUS", "hclm-no-seq": "HCLM w/o SEQ", "hclm": "HCLM"}
# Paper Table III (cluttered-stack-block-pyramid, trained with 6 grey cubes): success % with
# 6, 8, 10, 12, 14 and 16 grey cubes.
ADDITIONAL_BLOCKS = (6, 8, 10, 12, 14, 16)
TRAINED_ADDITIONAL = 6  # ClutterConfig's default: every cluttered run trains with 6
PAPER_TABLE_III = {"pp-only": (19, 23, 21, 13, 22, 20), "pp-random-push": (21, 14, 17, 14, 18, 24),
                   "romannet": (0, 0, 0, 0, 0, 0), "romannet-demo": (24, 33, 31, 30, 22, 34),
                   "hclm": (87, 83, 81, 76, 76, 70)}
# Transporter Networks (Zeng et al. 2020), 100 demos: test success % (as issue 4 quotes them).
TRANSPORTER_100_DEMOS = {"block-insertion": 100, "place-red-in-green": 100}
# Ravens' scripted oracles (what issue 3 asks ours to match): success %.
RAVENS_ORACLE = {"block-insertion": 100, "place-red-in-green": 100, "align-box-corner": 100,
                 "packing-boxes": 100, "stack-block-pyramid": 90}
METHOD_NAMES = {"pp-only": "Pick&Place-only", "pp-random-push": "Pick&Place+Random push",
                "pp-object-push": "Pick&Place+object-pixel push (ours, not the paper's)",
                "romannet": "RoManNet", "romannet-demo": "RoManNet-demo",
                "romannet-demo-two-stream": "RoManNet-demo's high level and push net + HCLM's "
                                            "two-stream option (ours, not the paper's)",
                "hclm": "HCLM"}
CLUTTERED = "cluttered-"
DEFAULT_LAYOUT = "column"  # ClutterConfig.layout's default; "pile" rows are labelled
# Methods whose run is a pick&place option trained by BC (``romannet_bc_train.BC_METHODS``;
# romannet-bc: RoManNet-demo's pick and place GR-ConvNets, ours to measure).
BC_METHODS = ("transporter", "two-stream", "romannet-bc")


def _load_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _option_kind(d: dict) -> str:
    """``oracle`` / ``bc`` / ``rl`` (RoManNet: pick and place learned by RL) / ``-`` (BC runs,
    which are the option) of a results dict."""
    opt = d.get("pick_place_option_kind") or d.get("pick_place_option")
    if not opt:
        return "-"
    if opt == "rl":
        return "rl"
    return "oracle" if str(opt).startswith("oracle") else "bc"


def _train_method(d: dict) -> str | None:
    """The method of a results.json; a ``romannet-demo`` run written before RoManNet-demo had
    its own GR-ConvNet option (its option a two-stream BC run) is ``romannet-demo-two-stream``,
    not the paper's row. An HCLM run whose ``train.hrl`` settings differ from its preset's
    (``--set train.hrl.*``) carries them, e.g. ``hclm [updates_per_step=0.8]``, so that it never
    stands in a table's plain HCLM row (``hrl_overrides``)."""
    method = d.get("method")
    if method == "romannet-demo" and str(d.get("pick_place_option", "")).startswith("bc two-stream"):
        return "romannet-demo-two-stream"
    changed = hrl_overrides(d)
    return f"{method} [{', '.join(changed)}]" if changed else method


# ``train.hrl`` fields that change how an update or a decision is computed, not its result
# (push_maps and online_rotations: tests/test_hrl_update.py's equivalence tests; act_chunk and
# update_chunk: chunking), that the method's name already says (the ablations), or that a
# table cell already shows (epochs).
HRL_NEUTRAL_FIELDS = ("push_maps", "online_rotations", "act_chunk", "update_chunk", "use_seq",
                      "use_tsus", "high_level", "epochs")


@functools.lru_cache(maxsize=None)
def _preset_hrl(preset: str, task: str | None = None) -> dict:
    """A preset's ``train.hrl`` on ``task`` as today's code builds it, flattened to dotted keys
    ({} where it cannot be built here)."""
    try:
        from hclm_jax.training import checkpoints, hrl_train
        return _dotted(checkpoints.to_jsonable(hrl_train.preset_config(preset, task=task).hrl))
    except (ImportError, ValueError, KeyError):
        return {}


def _dotted(d: dict) -> dict:
    return {k.replace("/", "."): v for k, v in metrics.flatten("", d).items()}


def hrl_overrides(d: dict) -> list[str]:
    """``KEY=VALUE`` (dotted under ``train.hrl``) of each field of an HCLM results.json's
    ``config.train.hrl`` that differs from its preset's today, leaving out
    ``HRL_NEUTRAL_FIELDS``; [] for other runs, for runs without a known preset, and where the
    preset's config cannot be built here."""
    hrl = (((d.get("config") or {}).get("train") or {}).get("hrl"))
    preset = d.get("preset")
    if not isinstance(hrl, dict) or not preset or not str(d.get("method", "")).startswith("hclm"):
        return []
    task = d.get("task")
    theirs = _preset_hrl(str(preset), task if isinstance(task, str) else None)
    if not theirs:
        return []
    mine = _dotted(hrl)
    return [f"{k}={mine[k]}" for k in sorted(mine)
            if k.split(".")[0] not in HRL_NEUTRAL_FIELDS and k in theirs and mine[k] != theirs[k]]


def _labels(d: dict) -> dict:
    """Preset / scale / option / CLIP labels of a results or evaluate dict; results written
    before the labels existed are ``unlabelled`` (never shown as paper scale)."""
    preset = d.get("preset") or (d.get("config") or {}).get("preset") or "unlabelled"
    return {"preset": preset, "scale": d.get("scale") or ("unlabelled" if preset == "unlabelled"
                                                           else "custom"),
            "option_kind": _option_kind(d), "clip": d.get("clip_weights_used")}


def _task_setting(d: dict, key: str):
    """The last ``task.KEY=VALUE`` value (a string) among a result's task settings (an HCLM
    run's or evaluation's ``task_settings``, ``experiments.evaluate --set``'s ``settings``), or
    None."""
    value = None
    for setting in [*(d.get("task_settings") or []), *(d.get("settings") or [])]:
        k, _, v = str(setting).partition("=")
        if k.strip() == f"task.{key}":
            value = v.strip()
    return value


def _layout(d: dict):
    """The grey cubes' layout (``ClutterConfig.layout``) of a cluttered result: ``column`` (the
    default drop) unless its settings say ``task.clutter.layout=...``; None for clean tasks."""
    if not str(d.get("task", "")).startswith(CLUTTERED):
        return None
    return _task_setting(d, "clutter.layout") or DEFAULT_LAYOUT


def _scene(r) -> str:
    """A record's layout label for a table cell: empty for the default column drop."""
    layout = r.get("layout")
    return "" if layout in (None, DEFAULT_LAYOUT) else f", {layout} layout"


def _n_additional(d: dict):
    """Grey cubes of the scene a result was measured in: the evaluate JSON's ``n_additional``,
    else a ``task.clutter.n_additional`` task setting, else the run config's task clutter, else
    the default 6 (cluttered tasks; None for clean ones)."""
    if not str(d.get("task", "")).startswith(CLUTTERED):
        return None
    if d.get("n_additional") is not None:
        return int(d["n_additional"])
    if _task_setting(d, "clutter.n_additional") is not None:
        return int(_task_setting(d, "clutter.n_additional"))
    clutter = (((d.get("config") or {}).get("task") or {}).get("clutter") or {})
    return int(clutter.get("n_additional", TRAINED_ADDITIONAL))


def collect_runs(roots) -> list[dict]:
    """Records {"kind": "train"|"evaluate", "method", "task", "success", "length",
    "episodes", "device", "wall_s", "path", "option", "preset", "scale", "option_kind", "clip",
    "n_additional", "layout"; training runs also "epochs", "planned_epochs"} of every
    results/evaluate JSON found (evaluations of BC options and of HCLM runs,
    ``experiments.evaluate``)."""
    out = []
    for root in roots:
        for path in sorted(Path(root).rglob("*.json")):
            d = _load_json(path)
            if not isinstance(d, dict) or "task" not in d:
                continue
            if d.get("part_of"):  # one seed of a several-seed HCLM run: that run's row has it
                continue
            if "test_success_rate" in d:  # results.json of experiments.train
                out.append({"kind": "train", "method": _train_method(d), "task": d["task"],
                            "success": d["test_success_rate"],
                            "length": d.get("test_mean_episode_length"),
                            "episodes": d.get("test_episodes"), "device": d.get("device"),
                            "wall_s": d.get("wall_time_s"), "path": str(path),
                            "option": d.get("pick_place_option"),
                            "stopped_by_time_budget": d.get("stopped_by_time_budget"),
                            "epochs": d.get("epochs"), "planned_epochs": _planned_epochs(d),
                            "n_additional": _n_additional(d), "layout": _layout(d),
                            **_seeds(d), **_labels(d)})
                if d.get("pick_place_only_success_rate") is not None:
                    out.append(_pick_place_only(d, path))
            elif "success_rate" in d and "trained_on" in d:  # experiments.evaluate
                method = d.get("method")
                if d["task"].startswith(CLUTTERED) and not str(d["trained_on"]).startswith(CLUTTERED):
                    base = {"pp-random-push": "pp-random-push",
                            "pp-object-push": "pp-object-push"}.get(d.get("policy"), "pp-only")
                    method = base if method == "two-stream" else f"{base} ({method})"
                out.append({"kind": "evaluate", "method": method, "task": d["task"],
                            "success": d["success_rate"],
                            "length": d.get("mean_length", d.get("mean_episode_length")),
                            "episodes": d.get("episodes"), "device": d.get("device"),
                            "wall_s": d.get("wall_time_s"), "path": str(path),
                            "n_additional": _n_additional(d), "layout": _layout(d),
                            **_labels(d)})
    return out


def _planned_epochs(d: dict):
    """The epochs an HRL run's config planned (``train.hrl.epochs``), or None (BC runs)."""
    return (((d.get("config") or {}).get("train") or {}).get("hrl") or {}).get("epochs")


def _epochs(r) -> str:
    """"E epochs, " (or "E of P epochs, " for a run its time budget cut) for an HRL run's
    table cell, so that rows trained for different lengths are told apart; "" if unknown."""
    if r.get("epochs") is None:
        return ""
    planned = r.get("planned_epochs")
    if planned is not None and planned != r["epochs"]:
        return f"{r['epochs']} of {planned} epochs, "
    return f"{r['epochs']} epochs, "


def _pick_place_only(d: dict, path: Path) -> dict:
    """The Pick&Place-only record an HCLM run measured on its own test episodes
    (``compare_pick_place_only``: its option alone, same seeds and scene): ``pp-only``, or
    ``pp-only (transporter)`` when the option is a Transporter run rather than two-stream."""
    option = str(d.get("pick_place_option") or "")
    transporter = "transporter" in option and "two-stream" not in option
    return {"kind": "evaluate", "method": "pp-only (transporter)" if transporter else "pp-only",
            "task": d["task"], "success": d["pick_place_only_success_rate"],
            "length": d.get("pick_place_only_mean_episode_length"),
            "episodes": d.get("test_episodes"), "device": d.get("device"), "wall_s": None,
            "path": f"{path} (pick_place_only_*)", "option": d.get("pick_place_option"),
            "n_additional": _n_additional(d), "layout": _layout(d), **_labels(d)}


def _seeds(d: dict) -> dict:
    """``{"n_seeds", "success_std"}`` of a several-seed BC or HCLM run's results.json (``--seeds``:
    ``test_success_rate`` is then the mean over seeds), else ``{}``."""
    if not d.get("per_seed") or d.get("test_success_rate_std") is None:
        return {}
    return {"n_seeds": len(d["per_seed"]), "success_std": d["test_success_rate_std"]}


def _success(r) -> str:
    """A run's success %, as mean ± std over its seeds for a several-seed run."""
    if r.get("n_seeds"):
        return f"{_pct(r['success'])} ± {_pct(r['success_std'])} ({r['n_seeds']} seeds)"
    return _pct(r["success"])


def read_bench(paths) -> list[dict]:
    rows = []
    for p in paths:
        for line in Path(p).read_text().splitlines():
            line = line.strip()
            if line:
                try:
                    rows.append(json.loads(line))
                except ValueError:
                    raise SystemExit(f"error: {p} is not a JSON-lines file (bad line {line[:60]!r})")
    return rows


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f}"


def _num(x, fmt="{:.2f}") -> str:
    return "-" if x is None else fmt.format(x)


def _note(r, prefix: str = "") -> str:
    """Episodes, epochs trained (HRL runs), device, run path and a time-budget cut, for a
    table's last column."""
    note = f"{r['episodes']}, {_epochs(r)}{r['device']}, {prefix}`{r['path']}`"
    return note + (" (training cut by its time budget)" if r.get("stopped_by_time_budget") else "")


def table_cluttered(runs) -> list[str]:
    lines = ["## HCLM and baselines on ClutteredRavens (paper Table II)", "",
             "Success % / mean episode length; paper = PyBullet (HCLM paper), ours = MuJoCo-MJX "
             "(episodes, device in the last column).", "",
             "| task | method | paper | ours | ours: episodes, device, run |",
             "| --- | --- | --- | --- | --- |"]
    for task in PAPER_TABLE_II["hclm"]:
        for method, name in METHOD_NAMES.items():
            if method not in PAPER_TABLE_II:  # our variants have no paper row
                continue
            paper = PAPER_TABLE_II[method][task]
            mine = [r for r in runs if r["task"] == task and r["method"] == method]
            if not mine:
                lines.append(f"| {task} | {name} | {paper[0]} / {paper[1]:.2f} | - | |")
            for r in mine:
                note = _note(r, f"option {r['option_kind']}, CLIP {_clip(r)}{_scene(r)}, ")
                lines.append(f"| {task} | {name} | {paper[0]} / {paper[1]:.2f} | "
                             f"{_success(r)} / {_num(r['length'])} | {note} |")
    return lines


def _has_ablations(runs) -> bool:
    """Whether ``runs`` hold a trained run of an ablation of Table IV (not plain HCLM)."""
    return any(r["method"] in ABLATION_NAMES and r["method"] != "hclm" and r["kind"] == "train"
               for r in runs)


def table_ablations(runs, paper_scale: bool = True) -> list[str]:
    """Paper Table IV (ablations) with our paper-scale rows, or (``paper_scale`` False) our
    rows below paper scale, grouped by task, preset, option and CLIP, the paper's numbers
    beside them for reference only."""
    task = "cluttered-stack-block-pyramid"
    if paper_scale:
        lines = [f"## Ablations on {task} (paper Table IV)", "",
                 "| method | paper | ours (any cluttered task) | ours: task, episodes, device, run |",
                 "| --- | --- | --- | --- |"]
    else:
        lines = ["## Ablations below paper scale (paper Table IV beside, for reference)", "",
                 f"Success % / mean episode length; paper = {task} in PyBullet at paper scale, "
                 "not comparable with these rows (smaller networks, fewer episodes, another "
                 "task).", "",
                 "| task | preset, option, CLIP | method | paper | ours | episodes, device, run |",
                 "| --- | --- | --- | --- | --- | --- |"]
    trained = [r for r in runs if r["method"] in ABLATION_NAMES and r["kind"] == "train"]
    groups = sorted({(r["task"], r["preset"], r["option_kind"], _clip(r) + _scene(r))
                     for r in trained})
    if paper_scale:
        groups = [None]
    for g in groups:
        for method, name in ABLATION_NAMES.items():
            paper = PAPER_TABLE_IV[method]
            mine = [r for r in trained if r["method"] == method
                    and (g is None or (r["task"], r["preset"], r["option_kind"],
                                       _clip(r) + _scene(r)) == g)]
            cells = f"{paper[0]} / {paper[1]:.2f}"
            if g is not None:
                head = f"| {g[0]} | {g[1]}, option {g[2]}, CLIP {g[3]} | {name} | {cells} |"
            else:
                head = f"| {name} | {cells} |"
            if not mine:
                lines.append(f"{head} - | |")
            for r in mine:
                where = (f"{r['episodes']}, {_epochs(r)}{r['device']}, `{r['path']}`"
                         if g is not None else f"{r['task']}{_scene(r)}, {r['episodes']}, "
                         f"{_epochs(r)}{r['device']}, option {r['option_kind']}, "
                         f"`{r['path']}`")
                lines.append(f"{head} {_success(r)} / {_num(r['length'])} | {where} |")
    return lines


def _generalization_rows(runs) -> dict:
    """{(task, method, preset, option kind, CLIP, layout label): {n_additional: record}} of the
    method and label groups measured at more than the trained 6 grey cubes; per cube count the record with
    the most episodes (ties: the last path)."""
    groups: dict = {}
    for r in sorted(runs, key=lambda r: r["path"]):
        if r.get("n_additional") is None:
            continue
        key = (r["task"], str(r["method"]), r["preset"], r["option_kind"], _clip(r), _scene(r))
        cell = groups.setdefault(key, {})
        old = cell.get(r["n_additional"])
        if old is None or (r["episodes"] or 0) >= (old["episodes"] or 0):
            cell[r["n_additional"]] = r
    return {k: v for k, v in groups.items() if any(n != TRAINED_ADDITIONAL for n in v)}


def table_generalization(runs, paper_scale: bool) -> list[str]:
    """Paper Table III (more grey cubes than the 6 of training) with our paper-scale rows, or
    (``paper_scale`` False) our rows below paper scale in a table of their own."""
    head = "| " + " | ".join(str(n) for n in ADDITIONAL_BLOCKS) + " |"
    sep = " --- |" * len(ADDITIONAL_BLOCKS)
    groups = _generalization_rows(runs)
    if paper_scale:
        lines = ["## Generalization to more grey cubes (paper Table III)", "",
                 "Success % with 6..16 grey cubes, every policy trained with 6; paper = "
                 "cluttered-stack-block-pyramid in PyBullet; ours: task in the first column. "
                 + LAYOUT_NOTE,
                 "",
                 "| task | method | source " + head, "| --- | --- | ---" + " |" + sep]
        for method, name in METHOD_NAMES.items():
            if method in PAPER_TABLE_III:
                cells = " | ".join(str(x) for x in PAPER_TABLE_III[method])
                lines.append(f"| cluttered-stack-block-pyramid | {name} | paper | {cells} |")
    else:
        lines = ["## Generalization to more grey cubes below paper scale", "",
                 "Success % with 6..16 grey cubes, every policy trained with 6 (same test seeds "
                 "per column); not comparable with the paper's Table III. " + LAYOUT_NOTE, "",
                 "| task | method | preset, option, CLIP " + head, "| --- | --- | ---" + " |" + sep]
    for (task, method, preset, option, clip, scene), cell in sorted(groups.items()):
        cells = " | ".join(_pct(cell[n]["success"]) if n in cell else "-"
                           for n in ADDITIONAL_BLOCKS)
        name = METHOD_NAMES.get(method, method)
        src = (f"ours{scene}" if paper_scale else f"{preset}, option {option}, CLIP {clip}{scene}"
               ) + _accelerators(cell.values())
        lines.append(f"| {task} | {name} | {src} | {cells} |")
    return lines


def _accelerators(records) -> str:
    """", on DEVICE[ and DEVICE]" for a row measured (in part) on an accelerator, so that a row
    run on a GPU is told apart from the CPU rows beside it; "" for rows measured on CPUs."""
    devices = sorted({str(r.get("device")) for r in records})
    if all(d.startswith("cpu") for d in devices):
        return ""
    return ", on " + " and ".join(devices)


LAYOUT_NOTE = ("Rows without a layout label use the default column drop, which throws more "
               "cubes off the targets as the count grows (docs/results.md, session 12): those "
               "columns do not measure harder clutter. Rows labelled pile layout "
               "(`--set task.clutter.layout=pile`) build the cubes round and on the targets, "
               "so clutter grows with the count (docs/results.md, session 15).")


def table_bc(runs) -> list[str]:
    """One row per BC run (results.json) of a method of ``BC_METHODS``, named by its method,
    with its preset and CLIP label; the paper column is the Transporter's for every method."""
    lines = ["## Pick&place options by BC, clean tasks (Transporter paper, 100 demos)", "",
             "| task | method | Transporter paper % | ours % | ours: episodes, device, run |",
             "| --- | --- | --- | --- | --- |"]
    for r in runs:
        if r["kind"] != "train" or r["method"] not in BC_METHODS:
            continue
        paper = TRANSPORTER_100_DEMOS.get(r["task"])
        note = _note(r, f"preset {r['preset']}, CLIP {_clip(r)}, ")
        lines.append(f"| {r['task']} | {r['method']} | {_num(paper, '{:g}')} | "
                     f"{_success(r)} | {note} |")
    return lines


def table_oracle(bench) -> list[str]:
    lines = ["## Oracles", "",
             "| task | Ravens oracle % | ours % | mean length | episodes | demos/s | device |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in bench:
        if r.get("what") != "oracle" or "error" in r:
            continue
        lines.append(f"| {r['task']} | {_num(RAVENS_ORACLE.get(r['task']), '{:g}')} | "
                     f"{_pct(r['success_rate'])} | {_num(r['mean_episode_length'])} | "
                     f"{r['episodes']} | {_num(r['demos_per_s'], '{:.1f}')} | {r['device']} |")
    return lines


def table_env(bench) -> list[str]:
    lines = ["## Simulator throughput (`experiments.bench --what env`)", "",
             "| device | blocks | batch | primitives/s | heightmaps/s | physics steps/primitive "
             "| share of raw MJX stepping | compile s | peak MB |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in bench:
        if r.get("what") != "env" or "error" in r:
            continue
        comp = r.get("compile_s", (r.get("compile_reset_s") or 0) + (r.get("compile_step_s") or 0))
        lines.append(f"| {r['device']} | {r['blocks']} | {r['batch']} | "
                     f"{r['primitives_per_s']:.1f} | {r['heightmaps_per_s']:.0f} | "
                     f"{r['physics_steps_per_primitive']:.0f} | "
                     f"{_num(r.get('raw_mjx_share'))} | {comp:.0f} | "
                     f"{r['peak_memory_mb']:.0f} |")
    return lines


def _clip(r) -> str:
    return "-" if r.get("clip") is None else ("yes" if r["clip"] else "no")


def table_small_scale(runs) -> list[str]:
    """Every run that is not paper scale, in one table without the paper's numbers."""
    lines = ["## Runs below paper scale (CPU `cpu` preset, smoke runs, unlabelled)", "",
             "Not comparable with the paper's numbers: smaller networks at half resolution "
             "(`cpu`), or smoke runs (`small`) that learn nothing. Option: the pick&place option "
             "(bc = a trained BC checkpoint, oracle = the task's scripted oracle, - = the row is "
             "itself a BC run).", "",
             "| task | method | preset | option | CLIP | success % | mean length | episodes, "
             "device, run |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    rows = sorted((r for r in runs if r.get("scale") != "paper"),
                  key=lambda r: (r["task"], str(r["method"]), r["path"]))
    for r in rows:
        note = _note(r)
        lines.append(f"| {r['task']}{_scene(r)} | {r['method']} | {r['preset']} | {r['option_kind']} | "
                     f"{_clip(r)} | {_success(r)} | {_num(r['length'])} | {note} |")
    return lines


def render(runs, bench) -> str:
    parts = [["# hclm-jax: measured results beside the paper's", ""]]
    paper = [r for r in runs if r.get("scale") == "paper"]
    parts.append(table_cluttered(paper))
    parts.append(table_ablations(paper))
    parts.append(table_generalization(paper, paper_scale=True))
    parts.append(table_bc(paper))
    if len(paper) < len(runs):
        parts.append(table_small_scale(runs))
        small = [r for r in runs if r.get("scale") != "paper"]
        if _has_ablations(small):
            parts.append(table_ablations(small, paper_scale=False))
        if _generalization_rows(small):
            parts.append(table_generalization(small, paper_scale=False))
    if any(r.get("what") == "oracle" for r in bench):
        parts.append(table_oracle(bench))
    if any(r.get("what") == "env" for r in bench):
        parts.append(table_env(bench))
    return "\n\n".join("\n".join(p) for p in parts) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.report", description=__doc__.split("\n")[0])
    p.add_argument("--runs", nargs="*", default=["runs"], help="run directories to search")
    p.add_argument("--bench", nargs="*", default=[], help="JSON-lines files of experiments.bench")
    p.add_argument("--out", default=None, help="write the Markdown here instead of printing it")
    args = p.parse_args(argv)
    for f in args.bench:
        if not Path(f).is_file():
            p.error(f"--bench file {f} does not exist")
    runs = collect_runs([r for r in args.runs if Path(r).is_dir()])
    bench = read_bench(args.bench)
    if not runs and not bench:
        print(f"error: no results.json, evaluate JSON or bench rows found under {args.runs} "
              f"{args.bench}; run python -m experiments.train / evaluate / bench first",
              file=sys.stderr)
        return 1
    text = render(runs, bench)
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
