"""Session 36 (issue 12): where one jitted update's time goes in a Perfetto trace that
``jax.profiler.trace(..., create_perfetto_trace=True)`` wrote on a GPU (``bc_rate.py`` with
``BC_RATE_PROFILE``): the GPU's kernels (count, busy time, gaps between them) against the
host's time in XLA's thunk loop (``GpuExecutable::ExecuteThunks``) and CUDA-graph launches.
A GPU busy nearly all of the span is limited by its kernels; a host whose thunk loop takes
about as long as the span, with gaps on the GPU, is what limits the update.

    python docs/result-files/session36/cpu/trace_summary.py PERFETTO_TRACE.json.gz [UPDATES]
"""
import collections
import gzip
import json
import sys


def main(path, updates="2"):
    n_up = int(updates)
    data = json.load(gzip.open(path))
    events = data["traceEvents"] if isinstance(data, dict) else data
    procs = {e["pid"]: e["args"]["name"] for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    gpu_pids = {p for p, name in procs.items() if "GPU" in name}
    gpu = sorted((e for e in events if e.get("ph") == "X" and e["pid"] in gpu_pids),
                 key=lambda e: e["ts"])
    host = [e for e in events if e.get("ph") == "X" and e["pid"] not in gpu_pids]
    if not gpu:
        raise SystemExit(f"{path}: no GPU events (processes: {sorted(procs.values())})")
    span = gpu[-1]["ts"] + gpu[-1]["dur"] - gpu[0]["ts"]
    busy = sum(e["dur"] for e in gpu)
    gaps = [b["ts"] - (a["ts"] + a["dur"]) for a, b in zip(gpu, gpu[1:])]
    durs = sorted(e["dur"] for e in gpu)
    per = collections.defaultdict(float)
    count = collections.Counter()
    for e in host:
        per[e["name"]] += e["dur"]
        count[e["name"]] += 1
    thunks = sum(v for k, v in per.items() if k.endswith("GpuExecutable::ExecuteThunks"))
    graphs = sum(c for k, c in count.items() if k.startswith("cuGraphLaunch"))
    out = {"trace": path, "updates": n_up, "gpu_kernels_per_update": len(gpu) / n_up,
           "gpu_span_ms_per_update": span / 1e3 / n_up, "gpu_busy_share": busy / span,
           "gaps_over_50us": sum(1 for g in gaps if g > 50),
           "gap_ms_per_update": sum(max(0.0, g) for g in gaps) / 1e3 / n_up,
           "kernel_us_p10_p50_p90": [durs[len(durs) // 10], durs[len(durs) // 2],
                                     durs[9 * len(durs) // 10]],
           "kernels_under_5us": sum(1 for d in durs if d < 5) / n_up,
           "host_execute_thunks_ms_per_update": thunks / 1e3 / n_up,
           "cuda_graph_launches_per_update": graphs / n_up}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:])
