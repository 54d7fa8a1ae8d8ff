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
    rows = profile_env_step.summarise_trace(ProfileData.from_file(str(path)), env_steps=2, top=2)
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


# The same stream with the stats a GPU kernel carries: the first kernel names its JAX op (tf_op), the second only
# its HLO instruction (hlo_op), the third's own name is the instruction's (as XLA names fusion kernels) while its
# stats name the command buffer it ran from, and a library kernel run from a command buffer names nothing the
# program's text holds.
STAGE_TRACE = """
planes { id: 1 name: "/device:GPU:0"
  lines { id: 1 name: "Stream #7" timestamp_ns: 1000
    events { metadata_id: 1 offset_ps: 0 duration_ps: 2000000
             stats { metadata_id: 1 str_value: "jit(run)/while/body/step/forward/solve/while/body/_linesearch/mul" } }
    events { metadata_id: 2 offset_ps: 3000000 duration_ps: 3000000 stats { metadata_id: 2 str_value: "fusion.7" } }
    events { metadata_id: 3 offset_ps: 7000000 duration_ps: 1000000
             stats { metadata_id: 1 str_value: "command_buffer_2" } stats { metadata_id: 2 str_value: "command_buffer_2" } }
    events { metadata_id: 4 offset_ps: 9000000 duration_ps: 4000000 stats { metadata_id: 1 str_value: "command_buffer_2" } }
  }
  event_metadata { key: 1 value { id: 1 name: "loop_multiply_fusion" } }
  event_metadata { key: 2 value { id: 2 name: "input_reduce_fusion_3" } }
  event_metadata { key: 3 value { id: 3 name: "loop_add_fusion_2" } }
  event_metadata { key: 4 value { id: 4 name: "batch_trsm_left_kernel" } }
  stat_metadata { key: 1 value { id: 1 name: "tf_op" } }
  stat_metadata { key: 2 value { id: 2 name: "hlo_op" } }
}
"""

HLO_TEXT = """
  %fusion.7 = f32[200,33]{1,0} fusion(%p.1), kind=kInput, calls=%fc.7, metadata={op_name="jit(run)/while/body/step/forward/fwd_position/collision/reduce_sum" stack_frame_id=3}
  ROOT %input_reduce_fusion.4 = f32[200]{0} fusion(%p.2), kind=kInput, metadata={op_name="jit(run)/while/body/obs/sub"}
  %p.1 = f32[200,33]{1,0} parameter(0)
  %loop_add_fusion.2 = f32[200,33]{1,0} fusion(%p.1), kind=kLoop, metadata={op_name="jit(run)/while/body/step/forward/solve/while/body/_update_gradient/add"}
"""


def test_hlo_op_names_reads_each_instruction_under_its_name_and_its_kernel_name():
    names = profile_env_step.hlo_op_names(HLO_TEXT)
    collision = "jit(run)/while/body/step/forward/fwd_position/collision/reduce_sum"
    assert names["fusion.7"] == names["fusion_7"] == collision
    assert names["input_reduce_fusion_4"] == "jit(run)/while/body/obs/sub"
    assert "p.1" not in names  # no metadata


def test_stage_of_takes_the_two_innermost_stage_scopes():
    assert profile_env_step.stage_of("jit(run)/step/forward/solve/while/body/_linesearch/mul") == "solve/_linesearch"
    assert profile_env_step.stage_of("jit(run)/step/forward/fwd_position/collision/vmap/x") == "fwd_position/collision"
    assert profile_env_step.stage_of("jit(run)/step/euler/factor_m/jit(cholesky)") == "euler/factor_m"
    assert profile_env_step.stage_of("jit(run)/step/forward/fwd_acceleration/add") == "fwd_acceleration"
    assert profile_env_step.stage_of("jit(run)/while/body/obs/sub") == "outside mjx.step"


def test_the_stage_table_attributes_kernels_by_kernel_name_then_hlo_op_then_tf_op_never_a_command_buffer(tmp_path):
    path = tmp_path / "t.xplane.pb"
    path.write_bytes(ProfileData.text_proto_to_serialized_xspace(STAGE_TRACE))
    rows = profile_env_step.summarise_stages(ProfileData.from_file(str(path)),
                                             profile_env_step.hlo_op_names(HLO_TEXT), env_steps=2)
    table = {cells[0]: cells[1:] for cells in
             ([c.strip() for c in row.strip("|").split("|")] for row in rows[2:])}
    # per env step (2): kernels, µs, share of the 10 µs of kernels; sorted by time
    assert table == {"no instruction found": ["0.5", "2.0", "40.0%"],
                     "fwd_position/collision": ["0.5", "1.5", "30.0%"],
                     "solve/_linesearch": ["0.5", "1.0", "20.0%"],
                     "solve/_update_gradient": ["0.5", "0.5", "10.0%"]}
    assert list(table) == ["no instruction found", "fwd_position/collision", "solve/_linesearch",
                           "solve/_update_gradient"]


def test_the_attribution_table_shows_each_costliest_kernels_stats_and_stage(tmp_path):
    path = tmp_path / "t.xplane.pb"
    path.write_bytes(ProfileData.text_proto_to_serialized_xspace(STAGE_TRACE))
    rows = profile_env_step.summarise_kernel_attribution(ProfileData.from_file(str(path)),
                                                         profile_env_step.hlo_op_names(HLO_TEXT), env_steps=2, top=3)
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in rows[2:]]
    # the three costliest of the four kernels, by time per env step (2): 4, 3 and 2 µs
    assert [c[:3] for c in cells] == [["`batch_trsm_left_kernel`", "2.0", "0.5"],
                                      ["`input_reduce_fusion_3`", "1.5", "0.5"],
                                      ["`loop_multiply_fusion`", "1.0", "0.5"]]
    assert cells[0][3:] == ["``", "`command_buffer_2`", "no instruction found"]
    assert cells[1][3:] == ["`fusion.7`", "``", "fwd_position/collision"]
    assert cells[2][4:] == ["`jit(run)/while/body/step/forward/solve/while/body/_linesearch/mul`", "solve/_linesearch"]


def test_stage_scopes_name_the_stages_of_an_mjx_step_and_are_removed_after():
    import jax
    import mujoco
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver

    original = collision_driver.collision
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><geom type='plane' size='1 1 .1'/>"
        "<body pos='0 0 .1'><freejoint/><geom type='sphere' size='.1'/></body></worldbody></mujoco>")
    m, d = mjx.put_model(model), mjx.make_data(model)

    def stages():
        # The HLO as lowered, of a fresh function (no trace cache), not compiled: the persistent compilation cache,
        # whose key leaves out op_name, could hand back the other one's program (it did, in the full suite).
        text = jax.jit(lambda m, d: mjx.step(m, d)).lower(m, d).as_text(dialect="hlo", debug_info=True)
        return {profile_env_step.stage_of(op) for op in profile_env_step.hlo_op_names(text).values()}

    with profile_env_step.mjx_stage_scopes():
        scoped = stages()
    assert collision_driver.collision is original
    plain = stages()
    assert {"fwd_position/collision", "fwd_position/kinematics", "solve/_update_gradient"} <= scoped, scoped
    assert "fwd_position/collision" not in plain and "fwd_position" in plain  # MJX's own scopes only
