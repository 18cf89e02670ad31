"""Runs a mawm study's runs as Ray tasks; driven by `mawm study run --executor ray`.

The Rust side decides everything (which runs, their `mawm train` arguments, their logs) and
writes it to a JSON task file; this driver only places each run on the cluster as a task with
`num_cpus`/`num_gpus` resources and prints one JSON line per ended run on stdout:

    {"index": 3, "code": 0, "secs": 812.4, "node": "..."}   # the run's exit status
    {"index": 4, "state": "pending"}                         # stopped before it started
    {"index": 5, "error": "..."}                             # the task itself failed

Creating the stop file stops the study (`mawm` does it on SIGINT/SIGTERM; so does this driver):
every running task passes SIGINT to its `mawm train` (which writes its checkpoint and exits
130), tasks not yet started return "pending", and the driver exits once every task answered.

Every node must see the study directory, the `mawm` binary and the venv at the same paths
(a shared filesystem), as for any Ray job that writes files.

Usage: python ray_study.py TASKS.json --stop-file F [--address A] [--num-cpus N] [--num-gpus G]
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description="Runs a mawm study's runs as Ray tasks.")
    ap.add_argument("tasks", help="JSON file with the runs (written by mawm)")
    ap.add_argument("--address", default=None, help="an existing cluster (default: start a local one)")
    ap.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local cluster")
    ap.add_argument("--num-gpus", type=int, default=None, help="GPUs of a local cluster")
    ap.add_argument("--stop-file", required=True, help="created to stop the study")
    a = ap.parse_args(argv)
    with open(a.tasks) as f:
        tasks = json.load(f)

    try:
        import ray
    except ImportError:
        print("Ray is not installed in the project venv: run `make setup-ray`", file=sys.stderr)
        return 3

    common = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    if a.address:
        ray.init(address=a.address, **common)
    else:
        # A private local cluster on loopback, gone when the study ends. Its workers run at
        # normal priority (Ray's default niceness would starve the runs next to any other
        # work on the machine).
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(num_cpus=a.num_cpus, num_gpus=a.num_gpus, _node_ip_address="127.0.0.1", **common)

    # Stopping: the study creates the stop file (every node sees it); each running task then
    # passes SIGINT to its `mawm train`, and tasks not yet started return "pending". Signals
    # to this driver only create the file: it keeps collecting until every task has answered.
    stop_file = a.stop_file

    def on_signal(_sig, _frame):
        open(stop_file, "a").close()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    # No ray.get inside the task: a task blocked in ray.get lends its CPUs to the next task,
    # which would start more runs at once than the resources say.
    @ray.remote(max_retries=0)
    def run_one(task, stop_file):
        if os.path.exists(stop_file):
            return {"index": task["index"], "state": "pending"}
        env = dict(os.environ)
        env.update(task["env"])
        started = time.time()
        with open(task["log"], "ab") as log:
            child = subprocess.Popen(
                task["argv"], cwd=task["cwd"], env=env,
                stdin=subprocess.DEVNULL, stdout=log, stderr=log,
            )
        signalled = False
        while True:
            try:
                code = child.wait(timeout=0.5)
                break
            except subprocess.TimeoutExpired:
                if not signalled and os.path.exists(stop_file):
                    child.send_signal(signal.SIGINT)
                    signalled = True
        return {
            "index": task["index"],
            "code": code,
            "secs": time.time() - started,
            "node": ray.get_runtime_context().get_node_id(),
        }

    refs = {}
    for t in tasks:
        opts = {"num_cpus": t["num_cpus"], "num_gpus": t["num_gpus"]}
        refs[run_one.options(**opts).remote(t, stop_file)] = t["index"]
    left = list(refs)
    while left:
        done, left = ray.wait(left, num_returns=1, timeout=0.5)
        for r in done:
            try:
                out = ray.get(r)
            except Exception as e:  # the task (not the run) failed: a worker died, …
                out = {"index": refs[r], "error": f"{type(e).__name__}: {e}"}
            print(json.dumps(out), flush=True)
    ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
