"""Cold setup of the paper preset's hammer `ours` run on this CPU, split: build, trace+lower, compile, init+BC.

No persistent compilation cache (run.main turns it on; this calls the pieces of run.prepare directly)."""
import sys, time
import jax
from mjx_irl import run

args = run.build_parser().parse_args(["--task", "hammer", "--method", "ours", "--preset", "paper",
                                      "--iterations", "1", "--seed", "0", "--out", "/tmp/setup-probe"])
t0 = time.perf_counter()
options = run.resolve_options(args, None, jax.default_backend())
trainer = run.build_trainer(options, run.load_demo_set(options), None, None)
t1 = time.perf_counter()
lowered = jax.jit(trainer.step_chunk).lower(trainer.state_template()[0])
t2 = time.perf_counter()
compiled = lowered.compile()
t3 = time.perf_counter()
states = jax.block_until_ready(trainer.initial_state())
t4 = time.perf_counter()
print(f"{sys.argv[1] if len(sys.argv) > 1 else ''}: build {t1-t0:.1f} s, trace+lower step {t2-t1:.1f} s, "
      f"compile step {t3-t2:.1f} s, init (compile + BC) {t4-t3:.1f} s, total {t4-t0:.1f} s", flush=True)
