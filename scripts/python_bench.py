"""The bevgraph Python package's speed beside the CLI, in one run: `bevgraph eval` on the
10,000 generated scene pairs of `bevgraph bench eval --write-pairs` (process start, reading
both files and scoring) against `bevgraph.eval_stsu` on the same files in process, and on
the same scenes handed over in memory (numpy arrays; the time includes turning them into
the text the reader reads). Each is the best of REPEAT runs; the reports must be equal.

    python scripts/python_bench.py BEVGRAPH_BIN PAIRS_DIR OUT_JSON [REPEAT]

(scripts/python-bench.sh makes the pairs and runs it.)"""

import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import bevgraph


def best(fn, repeat):
    times, result = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def main():
    binary, pairs, out = sys.argv[1], sys.argv[2], sys.argv[3]
    repeat = int(sys.argv[4]) if len(sys.argv) > 4 else 3
    gt, pred = os.path.join(pairs, "gt.jsonl"), os.path.join(pairs, "pred.jsonl")
    with tempfile.TemporaryDirectory() as tmp:
        report_path = os.path.join(tmp, "report.json")

        def cli():
            subprocess.run([binary, "eval", "--gt", gt, "--pred", pred, "--json", report_path, "--quiet"], check=True)
            with open(report_path) as f:
                return json.load(f)

        cli_s, cli_report = best(cli, repeat)
    files_s, files_report = best(lambda: bevgraph.eval_stsu(gt, pred), repeat)
    gt_scenes = bevgraph.read_scenes(gt, kind="ground_truth")
    pred_scenes = bevgraph.read_scenes(pred)
    memory_s, memory_report = best(lambda: bevgraph.eval_stsu(gt_scenes, pred_scenes), repeat)
    assert files_report == cli_report, "the in-process report differs from the CLI's"
    assert memory_report == cli_report, "the in-memory report differs from the CLI's"
    result = {
        "what": "bevgraph eval (CLI process) vs bevgraph.eval_stsu in process, stsu-v1, best of %d" % repeat,
        "command": "scripts/python-bench.sh",
        "samples": cli_report["samples"],
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "cli_s": cli_s,
        "python_files_s": files_s,
        "python_memory_s": memory_s,
        "python_files_over_cli": files_s / cli_s,
        "python_memory_over_cli": memory_s / cli_s,
        "reports_equal": True,
    }
    with open(out, "w") as f:
        json.dump(result, f, indent=2)
        f.write("\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
