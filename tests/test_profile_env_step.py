"""``experiments/profile_env_step.py``: the trace summary against a hand-built trace and a brute-force union."""

import sys
from pathlib import Path

import numpy as np
from jax.profiler import ProfileData

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import profile_env_step  # noqa: E402

# One GPU stream with two kernels (a: 2 µs at 1 µs and 1 µs at 11 µs; b: 3 µs at 2 µs, overlapping a's first run),
# and a Python line the summary leaves out. Times in the proto: line timestamps in ns, event offsets in ps.
TRACE = """
planes { id: 1 name: "/device:GPU:0"
  lines { id: 1 name: "Stream #7" timestamp_ns: 1000
    events { metadata_id: 1 offset_ps: 0 duration_ps: 2000000 }
    events { metadata_id: 2 offset_ps: 1000000 duration_ps: 3000000 }
    events { metadata_id: 1 offset_ps: 10000000 duration_ps: 1000000 }
  }
  event_metadata { key: 1 value { id: 1 name: "fusion_a" } }
  event_metadata { key: 2 value { id: 2 name: "fusion_b" } }
}
planes { id: 2 name: "/host:CPU"
  lines { id: 1 name: "python" timestamp_ns: 0 events { metadata_id: 1 offset_ps: 0 duration_ps: 5000 } }
  event_metadata { key: 1 value { id: 1 name: "run" } }
}
"""


def test_the_summary_counts_sums_and_unions_each_line_per_env_step(tmp_path):
    path = tmp_path / "t.xplane.pb"
    path.write_bytes(ProfileData.text_proto_to_serialized_xspace(TRACE))
    rows = profile_env_step.summarise_trace(str(path), env_steps=2, top=2)
    assert len(rows) == 3, rows  # header, rule, the one stream: the python line is left out
    cells = [c.strip() for c in rows[2].strip("|").split("|")]
    # 3 events, 2 + 3 + 1 = 6 µs summed, union [1, 5) + [11, 12) = 5 µs busy; all per env step (2)
    assert cells[:5] == ["/device:GPU:0", "Stream #7", "1.5", "3.0", "2.5"]
    # by summed time, a (2 + 1 µs, 2 runs) and b (3 µs, 1 run) tie; the tie keeps the trace's order
    assert cells[5] == "`fusion_a` 1.5, 1.0; `fusion_b` 1.5, 0.5"


def test_busy_time_is_the_length_of_the_union_of_the_intervals():
    rng = np.random.default_rng(0)
    starts = rng.integers(0, 200, 40)
    durations = rng.integers(0, 30, 40)
    grid = np.zeros(300, bool)
    for s, d in zip(starts, durations):
        grid[s:s + d] = True
    events = [("e", float(s), float(d)) for s, d in zip(starts, durations)]
    assert profile_env_step.busy_ns(events) == grid.sum()
