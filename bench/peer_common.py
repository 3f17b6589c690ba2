"""What the PyTorch peers (peer_torch_attention.py, peer_torch_update.py) share: a fair BLAS for
PyTorch, and the machine facts printed beside every timing.

PyTorch 1.13 from Debian links the reference BLAS by default (about 10x slow); ensure_openblas()
re-executes the calling script with OpenBLAS (libopenblas0-openmp) first on the library path and
with OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE unset, so OpenBLAS picks its kernels for this CPU.
"""
import json
import os
import subprocess
import sys

OPENBLAS_DIR = "/usr/lib/x86_64-linux-gnu/openblas-openmp"
OPENBLAS_UNSET = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")


def ensure_openblas():
    """Re-exec with OpenBLAS first on the library path (only if that directory exists)."""
    if not os.path.isdir(OPENBLAS_DIR):
        print(f"note: {OPENBLAS_DIR} not found; PyTorch runs with its default BLAS", file=sys.stderr)
        return
    current = os.environ.get("LD_LIBRARY_PATH", "")
    if OPENBLAS_DIR in current.split(":") and not any(k in os.environ for k in OPENBLAS_UNSET):
        return
    env = {k: v for k, v in os.environ.items() if k not in OPENBLAS_UNSET}
    if OPENBLAS_DIR not in current.split(":"):
        env["LD_LIBRARY_PATH"] = OPENBLAS_DIR + (":" + current if current else "")
    os.execve(sys.executable, [sys.executable] + sys.argv, env)


def load_note(when):
    """The load average, and whether the machine was idle by it (timings are only fair idle)."""
    one, five, fifteen = os.getloadavg()
    cpus = os.cpu_count() or 1
    state = "idle" if one < 0.5 else ("busy" if one > 0.5 * cpus else "lightly loaded")
    return (f"load average {when}: {one:.2f} {five:.2f} {fifteen:.2f} on {cpus} CPUs "
            f"({state} by the 1-minute figure)")


def cpu_model():
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return "unknown (no lscpu)"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def benchmark_medians(bench, threads, flags):
    """Runs a Google Benchmark binary with OMP_NUM_THREADS=threads and the given flags (JSON out,
    aggregates only) and returns {benchmark name: real time in ms}, the median aggregate where
    there are repetitions; None when the binary is missing or its output cannot be read."""
    if not os.path.isfile(bench):
        print(f"note: C++ benchmark {bench} not found (build it, or pass --bench)", file=sys.stderr)
        return None
    env = dict(os.environ)
    env["OMP_NUM_THREADS"] = str(threads)
    cmd = [bench, "--benchmark_format=json", "--benchmark_report_aggregates_only=true"] + list(flags)
    print("running: OMP_NUM_THREADS=%d %s" % (threads, " ".join(cmd)), file=sys.stderr)
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        print(f"note: {bench} exited with {proc.returncode}: {proc.stderr[-500:]}", file=sys.stderr)
    try:
        data = json.loads(proc.stdout)
    except json.JSONDecodeError:
        print("note: could not parse the benchmark JSON output", file=sys.stderr)
        return None
    scale = {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}
    out = {}
    for b in data.get("benchmarks", []):
        # with repetitions, keep the median aggregate; without, the single run
        if b.get("run_type") == "aggregate" and b.get("aggregate_name") != "median":
            continue
        name = b.get("run_name", b["name"]).replace("/real_time", "")
        out[name] = b["real_time"] * scale.get(b.get("time_unit", "ns"), 1e-6)
    return out
