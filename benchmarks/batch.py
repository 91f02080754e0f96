"""Batch benchmark: mixed short jobs through the single commands one after another, then through ``sitepose batch``
on each engine (local processes, Ray) with 1 and 2 workers.

Figures: throughput (tasks/min, the engine's start excluded and reported apart), speed-up of 2 workers over 1,
the batch's overhead per task against the single commands (whole runs, and task by task for tasks of 5 s or
more), and whether every output is identical to the single command's (wall-clock fields excepted).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/batch.py [--jobs 40] [--engines local,ray]``.
Writes benchmarks/results/batch.json. The machine's load average is recorded beside the timings: on a shared
machine both the overhead and the speed-up are only as good as the CPUs that were free.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import yaml

import sitepose.cli.batch  # noqa: F401  (registers the sitepose commands with the batch)
from sitepose import __version__
from sitepose.batch.manifest import load_manifest
from sitepose.batch.plan import plan_tasks
from sitepose.batch.runner import run_batch
from sitepose.io.results import write_json_atomic

HERE = Path(__file__).resolve().parent
REAL_PCD = HERE.parent / "tests" / "data" / "lidar" / "vlp16_nebula" / "1673400472138016708.pcd"
# Job kinds, cycled: (job name, stage, share of the jobs). markers-long clips (1,000 frames: with every tag in view
# the tracker runs 450 frames in under 5 s) run 5 s or more as a single command.
KINDS = (("markers-short", "markers track", 0.3), ("ergo-score", "ergo score", 0.3), ("scan", "scan process", 0.15),
         ("keypoints", "keypoints predict", 0.1), ("markers-long", "markers track", 0.15))
TIMING_KEYS = {"frames_per_s", "timing_s"}


def _clip(path: Path, frames: int, scene, seed: int) -> None:
    from sitepose.synthetic.marker_scene import render_marker_frame, sweep_inclinations_deg

    truth, _ = sweep_inclinations_deg(min(frames, 24), 30.0, (30.0, -60.0 + seed % 7, -30.0), (3, 3, 3))
    images = [render_marker_frame(scene, a, rng=i).image for i, a in enumerate(truth)]
    v = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (480, 270))
    for i in range(frames):   # a long clip repeats its rendered frames (the tracker still works on each)
        v.write(images[i % len(images)])
    v.release()


def make_site(root: Path, n_jobs: int) -> Path:
    """Inputs for ``n_jobs`` tasks of the mixed kinds and the manifest naming them."""
    from typer.testing import CliRunner

    from sitepose.cli.main import app
    from sitepose.synthetic.marker_scene import MarkerLayout, make_marker_scene, scene_rig_dict

    if n_jobs < len(KINDS):
        raise SystemExit(f"--jobs: at least {len(KINDS)} (one of each kind)")
    counts = {name: max(1, int(share * n_jobs)) for name, _, share in KINDS}
    while sum(counts.values()) < n_jobs:   # the rest to the kinds furthest below their share
        name = max(KINDS, key=lambda k: k[2] * n_jobs - counts[k[0]])[0]
        counts[name] += 1
    scene = make_marker_scene(rng=0, width_px=480, height_px=270, distance_m=4.5,
                              layout=MarkerLayout(bucket_ids=(4, 5)), aim_inclinations_deg=(30.0, -60.0, -30.0))
    (root / "rig.yaml").write_text(yaml.safe_dump(scene_rig_dict(scene)))
    acts = ("squatting", "shoveling", "kneeling", "pushing", "lifting_both_hands", "tying_rebar")
    for name, _, _ in KINDS:
        (root / name).mkdir(parents=True)
    for k in range(counts["markers-short"]):
        _clip(root / "markers-short" / f"s{k:02d}.avi", 6, scene, k)
    for k in range(counts["markers-long"]):
        _clip(root / "markers-long" / f"l{k:02d}.avi", 1000, scene, k)
    for k in range(counts["ergo-score"]):
        r = CliRunner().invoke(app, ["ergo", "synth", acts[k % len(acts)], "--out",
                                     str(root / "ergo-score" / f"w{k:02d}.json"), "--frames", "30", "--seed", str(k)])
        assert r.exit_code == 0, r.output
    for k in range(counts["scan"]):
        shutil.copy(REAL_PCD, root / "scan" / f"c{k:02d}.pcd")
    r = CliRunner().invoke(app, ["synth", "images", "--n", "2", "--out", str(root / "kp-src"), "--size-px", "160",
                                 "--jobs", "1"])
    assert r.exit_code == 0, r.output
    for k in range(counts["keypoints"]):
        shutil.copytree(root / "kp-src" / "images", root / "keypoints" / f"k{k:02d}")
    jobs = [{"name": name, "stage": stage, "inputs": [f"{name}/*"] if name == "keypoints" else [name],
             **({"options": {"rig": "rig.yaml"}} if stage == "markers track" else {}),
             **({"options": {"threads": 1}} if stage == "keypoints predict" else {})}
            for name, stage, _ in KINDS]
    m = root / "manifest.yaml"
    m.write_text(yaml.safe_dump({"out": "out", "retries": 1, "jobs": jobs}))
    return m


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _self_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def run_singles(tasks, ref_root: Path) -> dict[str, float]:
    """Each task's command as a user runs it, one after another: ``sitepose ARGS --out NAME`` from its folder."""
    exe = Path(sys.executable).with_name("sitepose")
    cmd0 = [str(exe)] if exe.exists() else [sys.executable, "-c", "from sitepose.cli.main import main; main()"]
    walls = {}
    for t in tasks:
        d = ref_root / t.job
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        subprocess.run([*cmd0, *t.args, "--out", t.out_name], cwd=d, check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        walls[t.task_id] = time.perf_counter() - t0
    return walls


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def same_output(a: Path, b: Path) -> bool:
    """Byte-identical, or equal as JSON / JSON lines once wall-clock fields are dropped."""
    fa = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and not p.name.endswith(".sitepose-task.json"))
    fb = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    if fa != fb:
        return False
    for rel in fa:
        x, y = (a / rel).read_bytes(), (b / rel).read_bytes()
        if x == y:
            continue
        try:
            if rel.suffix == ".jsonl":
                ok = [_strip(json.loads(s)) for s in x.splitlines()] == [_strip(json.loads(s)) for s in y.splitlines()]
            else:
                ok = _strip(json.loads(x)) == _strip(json.loads(y))
        except ValueError:
            ok = False
        if not ok:
            return False
    return True


def _outputs_of(task, root: Path) -> tuple[Path, list[str]]:
    stem = task.out_name.rsplit(".", 1)[0] if "." in task.out_name else task.out_name
    names = [p.name for p in (root / task.job).iterdir() if p.name == task.out_name or
             (p.name.startswith(stem + ".") and not p.name.endswith(".sitepose-task.json"))]
    return root / task.job, names


def compare(tasks, out_root: Path, ref_root: Path, scratch: Path) -> int:
    """Tasks whose outputs equal the single command's."""
    n = 0
    for t in tasks:
        for side, root in (("a", out_root), ("b", ref_root)):
            d, names = _outputs_of(t, root)
            dst = scratch / side / t.task_id.replace("/", "_")
            dst.mkdir(parents=True)
            for name in names:
                (shutil.copytree if (d / name).is_dir() else shutil.copy)(d / name, dst / name)
        n += same_output(scratch / "a" / t.task_id.replace("/", "_"), scratch / "b" / t.task_id.replace("/", "_"))
    return n


def long_task_overhead(tasks, best: dict, mpath: Path, tmp: Path, engines=("local", "ray"), rounds: int = 3,
                       most: int = 3) -> dict:
    """Tasks of 5 s or more, measured in turn: the single command, then a batch of that task alone on each engine,
    ``rounds`` times.

    The same number of samples on every side, interleaved (a load that drifts hits all), each side's median: the
    batch's overhead per task (planning, hashing, staging, the record, the engine's dispatch) against the command
    run by hand. Ray's runtime is started once, before the rounds (its start is a per-batch cost, not per task).
    """
    data = yaml.safe_load(mpath.read_text())
    long = [t for t in tasks if best[t.task_id] >= 5.0][:most]
    if "ray" in engines:
        import ray

        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    rows = []
    for k, t in enumerate(long):
        job = next(j for j in data["jobs"] if j["name"] == t.job)
        times: dict[str, list[float]] = {"single": [], **{e: [] for e in engines}}
        for r in range(rounds):
            times["single"].append(run_singles([t], tmp / f"long-ref-{k}-{r}")[t.task_id])
            for e in engines:
                mp = tmp / f"manifest-long-{e}-{k}-{r}.yaml"
                one = {**job, "inputs": [str(Path(t.inputs[0]).relative_to(mpath.parent))]}
                mp.write_text(yaml.safe_dump({"out": f"out-long-{e}-{k}-{r}", "retries": 0, "jobs": [one]}))
                t0 = time.perf_counter()
                res = run_batch(load_manifest(mp), workers=1, ray=None if e == "local" else "auto")
                times[e].append(time.perf_counter() - t0)
                assert res.count("done") == 1, res.rows
        s_med = statistics.median(times["single"])
        row = {"task": t.task_id, **{f"{side}_s": [round(v, 3) for v in v_] for side, v_ in times.items()}}
        for e in engines:
            row[f"overhead_{e}_pct"] = round(100 * (statistics.median(times[e]) - s_med) / s_med, 1)
        rows.append(row)
    if "ray" in engines:
        ray.shutdown()
    out: dict = {"rounds": rounds, "tasks": rows}
    for e in engines:
        pct = [r[f"overhead_{e}_pct"] for r in rows]
        out[e] = {"overhead_pct_median": statistics.median(pct) if pct else None,
                  "overhead_pct_max": max(pct) if pct else None}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=40)
    ap.add_argument("--engines", default="local,ray")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "batch.json")
    ap.add_argument("--long-only", action="store_true",
                    help="Only the interleaved measure of tasks of 5 s or more, merged into --out.")
    args = ap.parse_args()
    load0 = os.getloadavg()
    if args.long_only:
        result = json.loads(args.out.read_text())
        with tempfile.TemporaryDirectory(prefix="sitepose-bench-batch-") as tmp:
            tmp = Path(tmp)
            mpath = make_site(tmp, args.jobs)
            tasks = plan_tasks(load_manifest(mpath))
            best = run_singles(tasks, tmp / "ref")
            result["long_tasks_interleaved"] = long_task_overhead(tasks, best, mpath, tmp, args.engines.split(","))
        result["long_tasks_interleaved"]["load_average_1min"] = {"start": round(load0[0], 2),
                                                                 "end": round(os.getloadavg()[0], 2)}
        write_json_atomic(args.out, result)
        print(json.dumps(result["long_tasks_interleaved"], indent=1))
        return
    with tempfile.TemporaryDirectory(prefix="sitepose-bench-batch-") as tmp:
        tmp = Path(tmp)
        mpath = make_site(tmp, args.jobs)
        tasks = plan_tasks(load_manifest(mpath))
        cpu0 = _children_cpu_s()
        t0 = time.perf_counter()
        singles = run_singles(tasks, tmp / "ref")
        seq_s = time.perf_counter() - t0
        seq_cpu_s = _children_cpu_s() - cpu0
        result = {"sitepose": __version__, "jobs": len(tasks), "cpus": os.cpu_count(),
                  "kinds": {name: sum(1 for t in tasks if t.job == name) for name, _, _ in KINDS},
                  "single_commands": {"wall_s": round(seq_s, 2), "cpu_s": round(seq_cpu_s, 2),
                                      "per_task_mean_s": round(seq_s / len(tasks), 3)},
                  "runs": {}}
        runs = []
        for engine in args.engines.split(","):
            for w in (1, 2):
                name = f"{engine}-{w}"
                data = yaml.safe_load(mpath.read_text())
                data["out"] = f"out-{name}"
                mp = tmp / f"manifest-{name}.yaml"
                mp.write_text(yaml.safe_dump(data))
                cpu0, self0 = _children_cpu_s(), _self_cpu_s()
                res = run_batch(load_manifest(mp), workers=w, ray=None if engine == "local" else "auto")
                work_s = res.wall_s - res.engine_start_s
                durations = {r["task"]: r["duration_s"] for r in res.rows}
                identical = compare(tasks, tmp / f"out-{name}", tmp / "ref", tmp / f"cmp-{name}")
                run = {"wall_s": round(res.wall_s, 2), "engine_start_s": round(res.engine_start_s, 2),
                       "tasks_per_min": round(len(tasks) / work_s * 60, 2), "done": res.count("done"),
                       "failed": res.failed, "identical_outputs": identical,
                       "cpu_s_tasks": round(_children_cpu_s() - cpu0, 2),
                       "cpu_s_driver": round(_self_cpu_s() - self0, 2)}
                if engine != "local":   # Ray's workers are not this process's children: their CPU is not seen
                    run.pop("cpu_s_tasks")
                runs.append((name, engine, w, work_s, durations))
                result["runs"][name] = run
                print(name, run, flush=True)
                shutil.rmtree(tmp / f"out-{name}", ignore_errors=True)
        # The single commands once more, after the batches: the baseline is each task's faster of the two passes,
        # so a load that drifts during the benchmark counts against the batch, never for it.
        cpu0 = _children_cpu_s()
        t0 = time.perf_counter()
        again = run_singles(tasks, tmp / "ref2")
        seq2_s, seq2_cpu_s = time.perf_counter() - t0, _children_cpu_s() - cpu0
        result["single_commands_after"] = {"wall_s": round(seq2_s, 2), "cpu_s": round(seq2_cpu_s, 2)}
        best = {k: min(singles[k], again[k]) for k in singles}
        base_s, base_cpu_s = sum(best.values()), min(seq_cpu_s, seq2_cpu_s)
        for name, engine, w, work_s, durations in runs:
            run = result["runs"][name]
            if w == 1 and engine == "local":
                # CPU seconds are what a loaded, shared machine does not blur: the batch's own cost per task.
                cpu_over = run["cpu_s_tasks"] + run["cpu_s_driver"] - base_cpu_s
                run["overhead_cpu_s_per_task"] = round(cpu_over / len(tasks), 3)
                run["overhead_cpu_pct"] = round(100 * cpu_over / base_cpu_s, 1)
            if w == 1:
                over = (work_s - base_s) / len(tasks)
                long = [(durations[t] - best[t]) / best[t] for t in best if best[t] >= 5.0]
                run["overhead_per_task_s"] = round(over, 3)
                run["overhead_per_task_pct"] = round(100 * over / (base_s / len(tasks)), 1)
                run["tasks_5s_or_more"] = len(long)
                if long:
                    run["overhead_5s_tasks_pct_median"] = round(100 * statistics.median(long), 1)
                    run["overhead_5s_tasks_pct_max"] = round(100 * max(long), 1)
        result["long_tasks_interleaved"] = long_task_overhead(tasks, best, mpath, tmp, args.engines.split(","))
        print("long tasks", result["long_tasks_interleaved"], flush=True)
        for engine in args.engines.split(","):
            r1, r2 = result["runs"].get(f"{engine}-1"), result["runs"].get(f"{engine}-2")
            if r1 and r2:
                result[f"speedup_2_over_1_{engine}"] = round(r2["tasks_per_min"] / r1["tasks_per_min"], 2)
    result["load_average_1min"] = {"start": round(load0[0], 2), "end": round(os.getloadavg()[0], 2)}
    result["note"] = ("Ray's start (a local runtime) is excluded from tasks_per_min and given as engine_start_s. "
                      "overhead_per_task compares a 1-worker batch with the same commands run one after another, "
                      "before and after the batches, each task's faster pass (wall clock; on a shared machine the "
                      "load drifts between the runs); overhead_cpu compares "
                      "their CPU seconds (the local engine's task processes and driver; Ray's workers are not "
                      "children of this process, so Ray has wall-clock figures only). long_tasks_interleaved: the "
                      "bar's figure for tasks of 5 s or more, each run alternately as the single command and as a "
                      "batch of that task alone (3 rounds, medians), so both sides have as many samples under the "
                      "same load.")
    write_json_atomic(args.out, result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
