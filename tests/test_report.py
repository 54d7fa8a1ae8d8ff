"""``experiments/report.py``: a benchmark stopped by its time limit still writes the rows it timed."""

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from child_process import wait_until

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
sys.path.insert(0, str(EXPERIMENTS))

from report import STOPPED_LINE, compile_all  # noqa: E402

# A stand-in benchmark: two rows timed, then a third "program" that runs for a minute in a worker thread
# (``report.in_worker``, as bench_env.py and profile_stages.py run their compilations and timings) while the main
# thread waits on it.
BENCHMARK = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {experiments!r})
    from report import compile_all, finish_report, in_worker, report_even_if_stopped
    lines = ["| program | s |", "|---|---|"]
    with report_even_if_stopped(lambda: lines, {out!r}):
        for name in ("a", "b"):
            lines.append(f"| {{name}} | 1.0 |")
            print(lines[-1], flush=True)
        in_worker(time.sleep, 60)
        lines.append("| c | 60.0 |")
    finish_report(lines, {out!r})
""")


def test_a_benchmark_stopped_by_sigterm_writes_its_rows_and_says_it_stopped(tmp_path):
    out = tmp_path / "table.md"
    process = subprocess.Popen([sys.executable, "-c", BENCHMARK.format(experiments=str(EXPERIMENTS), out=str(out))],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        printed = []
        wait_until(process, lambda: printed.append(process.stdout.readline().decode()) or "| b |" in printed[-1],
                   timeout_s=30, waiting_for="second row")
        time.sleep(0.5)  # into the worker's minute
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=20) == 130  # not held until the worker's minute ends
    finally:
        process.kill()
    table = out.read_text()
    assert "| a | 1.0 |" in table and "| b | 1.0 |" in table and STOPPED_LINE in table
    assert "| c |" not in table


def test_a_benchmark_that_ends_writes_no_stopped_line(tmp_path):
    out = tmp_path / "table.md"
    script = BENCHMARK.replace("in_worker(time.sleep, 60)", "in_worker(time.sleep, 0)").format(
        experiments=str(EXPERIMENTS), out=str(out))
    subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, timeout=60)
    table = out.read_text()
    assert "| c | 60.0 |" in table and STOPPED_LINE not in table


def test_compile_all_keeps_the_jobs_order():
    assert compile_all(lambda seconds: (time.sleep(seconds), seconds)[1], [0.2, 0.0, 0.1], 2) == [0.2, 0.0, 0.1]


def test_a_benchmark_stopped_while_compiling_does_not_wait_for_the_compilations(tmp_path):
    """``compile_all`` as bench_env.py and bench_train.py call it: one "compilation" of a minute in flight."""
    out = tmp_path / "table.md"
    script = BENCHMARK.replace("in_worker(time.sleep, 60)", "compile_all(time.sleep, [0, 60], 2)").format(
        experiments=str(EXPERIMENTS), out=str(out))
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        printed = []
        wait_until(process, lambda: printed.append(process.stdout.readline().decode()) or "| b |" in printed[-1],
                   timeout_s=30, waiting_for="second row")
        time.sleep(0.5)  # into the minute
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=20) == 130
    finally:
        process.kill()
    table = out.read_text()
    assert "| b | 1.0 |" in table and STOPPED_LINE in table and "| c |" not in table
