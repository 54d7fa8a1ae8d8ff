"""Our MJX Adroit tasks against the reference Gymnasium-Robotics envs (CPU).

Per task, one compile of each jitted function for the whole module (MJX compiles slowly on 2 CPU cores).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_irl.envs import TASKS, SimConfig, default_sim, make
from mjx_irl.envs.reference import evaluate_at_state, make_reference, set_state, v0_reward

NUM_RESET_STATES = 5
NUM_RANDOM_STATES = 15  # 20 states per task in all
# One env step (5 substeps) from identical states and actions: joint-position differences, ours vs the reference.
# They come from float32 vs float64, 3-4/4 vs 20/50 Newton/line-search iterations, no noslip (MJX has none), and
# contact geometry: the table is a plane (a capsule driven deep into it touches at both ends, where the shipped box
# reports one point), cylinders replaced by boxes, capsules and prisms. Most states agree closely; the worst are
# states where random actions press several fingers into the table or into each other. Measured on CPU, 2026-12-13
# (experiments/RESULTS.md); bounds are about 2x those measurements. Relocate's worst state has four fingers 0.7-2 cm
# deep in the table: 4 Newton iterations do not converge there (0.69 rad; 8 or more iterations: 0.10 rad).
ONE_STEP_MEDIAN_BOUND = 2e-3  # rad or m, median over the 20 states
ONE_STEP_CLOSE = 1e-2  # all states but at most one agree within this
# Pen (a 16-sided prism; its scale fixed on 2026-12-16): median 3.2e-4, worst 2.3e-3. The earlier prism, 1000x too
# small, collided with nothing and had 4.2e-4 / 1.1e-2, which this bound rejects.
ONE_STEP_WORST_BOUND = {"hammer": 1e-2, "door": 6e-2, "pen": 5e-3, "relocate": 1.0}


@functools.cache
def _compiled(task, sim):
    """The env and its jitted ``init_state`` (``dynamics`` static) and ``step``, each compiled once per module."""
    env = make(task, sim)
    return env, jax.jit(env.init_state, static_argnames="dynamics"), jax.jit(env.step)


@functools.cache
def _one_step_with(task, sim):
    """(env, one_step(qpos, qvel, params, action) -> State after one env step from that physical state).

    The step starts from positions alone (``dynamics=False``), as every reset does:
    ``test_reset_computes_positions_only_and_changes_nothing`` checks that the step comes out the same.
    """
    env, init, step = _compiled(task, sim)
    return env, lambda qpos, qvel, params, action: step(init(qpos, qvel, params, dynamics=False), action)


@functools.cache
def _pair(task):
    env, one_step = _one_step_with(task, default_sim(task))  # compiled once, shared with the contact-cap test
    ref = make_reference(task)
    _, init, _ = _compiled(task, default_sim(task))
    observe = jax.jit(env.observe)

    def evaluate(qpos, qvel, params):  # everything mj_forward computes: hammer's touch sensor needs the contacts
        return observe(init(qpos, qvel, params).data, params)

    return env, ref, evaluate, one_step


@functools.cache
def _states(task):
    """20 reference env states: resets, and states reached by random actions (with the actions that follow)."""
    env, ref, _, _ = _pair(task)
    rng = np.random.default_rng(0)
    states, actions = [], []
    for seed in range(NUM_RESET_STATES):
        ref.reset(seed=seed)
        states.append(ref.get_env_state())
        actions.append(rng.uniform(-1, 1, env.action_size).astype(np.float32))
    ref.reset(seed=100)
    while len(states) < NUM_RESET_STATES + NUM_RANDOM_STATES:
        for _ in range(7):
            ref.step(rng.uniform(-1, 1, env.action_size).astype(np.float32))
        states.append(ref.get_env_state())
        actions.append(rng.uniform(-1, 1, env.action_size).astype(np.float32))
    return states, actions


def _ours(env, state):
    qpos, qvel, params = env.from_reference_state(state)
    return jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), jax.tree.map(jnp.asarray, params)


@pytest.mark.parametrize("task", TASKS)
def test_same_state_same_observation_reward_and_success(task):
    env, ref, evaluate, _ = _pair(task)
    states, _ = _states(task)
    for i, state in enumerate(states):
        ref_obs, ref_reward, ref_goal = evaluate_at_state(task, ref, state)
        obs, reward, goal = evaluate(*_ours(env, state))
        assert obs.shape == ref_obs.shape == (env.observation_size,)
        np.testing.assert_allclose(np.asarray(obs), ref_obs, rtol=1e-5, atol=2e-5, err_msg=f"{task} state {i}")
        np.testing.assert_allclose(float(reward), ref_reward, rtol=1e-5, atol=1e-4, err_msg=f"{task} state {i}")
        assert bool(goal) == ref_goal, f"{task} state {i}"


def _one_step_diffs(task, env, one_step):
    """Max |qpos difference| after one env step from each of the 20 reference states, ours against the reference."""
    ref = _pair(task)[1]
    states, actions = _states(task)
    diffs = []
    for state, action in zip(states, actions):
        set_state(ref, state)
        _, v1_reward, _, _, _ = ref.step(action)
        ours = one_step(*_ours(env, state), jnp.asarray(action))
        diffs.append(float(np.max(np.abs(np.asarray(ours.data.qpos) - ref.data.qpos))))
        assert np.isfinite(v0_reward(task, ref, v1_reward))
    return diffs


@pytest.mark.parametrize("task", TASKS)
def test_one_step_same_physics(task, record_property):
    env, _, _, one_step = _pair(task)
    diffs = _one_step_diffs(task, env, one_step)
    median, worst = float(np.median(diffs)), max(diffs)
    record_property(f"{task}_one_step_qpos_diff_median", median)
    record_property(f"{task}_one_step_qpos_diff_worst", worst)
    print(f"{task}: one-step joint-position difference: median {median:.2e}, worst {worst:.2e}, "
          f"sorted {np.round(sorted(diffs), 5).tolist()}")
    assert median < ONE_STEP_MEDIAN_BOUND
    assert sum(d > ONE_STEP_CLOSE for d in diffs) <= 1
    assert worst < ONE_STEP_WORST_BOUND[task]


def test_elliptic_cones_keep_hammer_one_step_physics():
    """The noslip stand-in (``--cone elliptic``: hammer's defaults with elliptic cones) against the shipped
    reference, hammer's bounds.

    Its condim-3, least-friction self-collision pairs must act like the shipped frictionless condim-1 ones: with
    the pairs dropped instead, the worst state moved from 1.5e-3 to 2.0e-2, above the bound (RESULTS.md, 2026-12-15).
    Door is not held to its bound here: one of its states moves to 7.7e-2 under elliptic cones (RESULTS.md).
    """
    env, one_step = _one_step_with("hammer", dataclasses.replace(default_sim("hammer"), cone="elliptic"))
    assert env.mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    diffs = _one_step_diffs("hammer", env, one_step)
    print(f"hammer, elliptic cones: median {np.median(diffs):.2e}, worst {max(diffs):.2e}")
    assert np.median(diffs) < ONE_STEP_MEDIAN_BOUND
    assert max(diffs) < ONE_STEP_WORST_BOUND["hammer"]


def test_pen_rests_on_the_palm_where_the_reference_pen_rests():
    """Left alone (zero action, 60 steps = 0.6 s), the pen settles on the palm as in the reference.

    The palm boxes hold it (through the prism: MJX has no cylinder-box collision). Until 2026-12-16 the prism
    inherited the shipped assets' mesh scale of 0.001 and touched nothing: the pen fell through the hand (in MJX at
    0.2053 m after 0.6 s and still falling), which this catches. The pen does not come fully to rest: it slides
    slowly on the little finger's metacarpal box in both. Measured (CPU, 2026-12-16) at 0.6 s: reference 0.2348 m,
    ours 0.2352; with the shipped cylinder kept against the fingers (MJX's signed-distance collisions) it slid
    4 mm further along the box (0.2309). Hence 5 mm.
    """
    env, ref, _, one_step = _pair("pen")
    ref.reset(seed=3)
    state = ref.get_env_state()
    qpos, qvel, params = _ours(env, state)
    action = np.zeros(env.action_size, np.float32)
    for _ in range(60):
        ref.step(action)
        ours = one_step(qpos, qvel, params, jnp.asarray(action))
        qpos, qvel = ours.data.qpos, ours.data.qvel
    pen_body = env.mj_model.body("Object").id
    ref_height, height = float(ref.data.xpos[pen_body][2]), float(ours.data.xpos[pen_body][2])
    print(f"pen height after 0.6 s at rest: ours {height:.4f} m, reference {ref_height:.4f} m")
    assert ref_height > 0.2  # on the palm (the table top is at 0)
    assert abs(height - ref_height) < 5e-3


@pytest.mark.parametrize("task", TASKS)
def test_reset_distribution_matches_reference(task):
    """The randomised task parameters span the same ranges as the reference's resets."""
    env, ref, _, _ = _pair(task)
    keys = jax.random.split(jax.random.PRNGKey(1), 400)
    params = jax.vmap(env.sample_params)(keys)
    ref_params = []
    for seed in range(400):
        ref.reset(seed=seed)
        _, _, p = env.from_reference_state(ref.get_env_state())
        ref_params.append(p)
    for name in params:
        ours = np.asarray(params[name]).reshape(400, -1)
        theirs = np.stack([np.asarray(p[name]).ravel() for p in ref_params])
        spread = np.maximum(theirs.max(0) - theirs.min(0), 1e-6)
        # Same support: both samples' extremes agree to a few percent of the range (400 uniform draws land within
        # ~1 % of the true endpoints with high probability), and constant components stay constant.
        np.testing.assert_allclose(ours.min(0), theirs.min(0), atol=0.03 * spread.max() + 1e-6, err_msg=name)
        np.testing.assert_allclose(ours.max(0), theirs.max(0), atol=0.03 * spread.max() + 1e-6, err_msg=name)
        np.testing.assert_allclose(ours.mean(0), theirs.mean(0), atol=0.1 * spread.max() + 1e-6, err_msg=name)


@pytest.mark.parametrize("task", TASKS)
def test_reset_computes_positions_only_and_changes_nothing(task):
    """``reset`` skips ``mjx.forward``'s dynamics; its observation (to float32 round-off) and the step that follows
    (bit for bit) are those of a reset through the full ``mjx.forward`` (the ``mj_forward`` the reference's reset
    runs).

    The same compiled step runs from both states, so any field the step read from the reset data and that only the
    dynamics fill (contacts, constraint forces, accelerations, sensors) would show here as a difference.
    """
    env, init, step = _compiled(task, default_sim(task))
    reset = jax.jit(env.reset)
    rng = np.random.default_rng(1)
    for seed in range(4):
        light = reset(jax.random.PRNGKey(seed))
        params = env.task_params(light.info)
        full = init(*env.initial_qpos_qvel(params), params)
        assert not np.any(np.asarray(light.data.qacc)) and np.any(np.asarray(full.data.qacc))  # dynamics skipped
        # Two programs compute the positions (kinematics alone, and within forward), and XLA fuses them
        # differently: hammer's observations differ by 1 float32 ulp in places (1.2e-7, 2026-12-25).
        np.testing.assert_allclose(np.asarray(light.obs), np.asarray(full.obs), rtol=1e-6, atol=1e-6,
                                   err_msg=f"{task} seed {seed}")
        assert bool(light.metrics["goal_achieved"]) == bool(full.metrics["goal_achieved"])
        action = jnp.asarray(rng.uniform(-1, 1, env.action_size), jnp.float32)
        after_light, after_full = step(light, action), step(full, action)
        for name in ("qpos", "qvel", "qacc_warmstart"):
            np.testing.assert_array_equal(np.asarray(getattr(after_light.data, name)),
                                          np.asarray(getattr(after_full.data, name)), err_msg=f"{task} {name}")
        np.testing.assert_array_equal(np.asarray(after_light.obs), np.asarray(after_full.obs))
        assert float(after_light.reward) == float(after_full.reward)


def test_contact_cap_changes_nothing_until_reached():
    """The default contact cap (16 per condim) against no cap, and a cap of 2 that the states exceed.

    Relocate's 20 parity states include fingers pressed into the table and the ball. Uncapped and capped steps
    agree to float32 round-off (the cap reorders the contacts the solver sums over) unless the cap-reached flag is
    set; with a cap of 2 the flag is set in some states, and there the step differs.

    What round-off amounts to is measured per state: the uncapped step from the same state with its qvel moved by a
    round-off-sized 1e-6 (relative and absolute). Most states move by under 3e-6 that way and the capped step stays
    within 1e-5 of the uncapped one; one (index 15, fingers on the ball and the table, 4 unconverged Newton
    iterations) moves by 1.2e-4, and so does its capped step (at a cap of 16; 4e-6 at 32). The bound is the larger
    of 1e-5 and twice that state's own round-off response.
    """
    task = "relocate"
    states, actions = _states(task)
    default_cap = SimConfig().max_contact_points
    results, nudged = {}, []
    for cap in (-1, 2, default_cap):
        env, one_step = _one_step_with(task, SimConfig(max_contact_points=cap))
        results[cap] = []
        for s, a in zip(states, actions):
            qpos, qvel, params = _ours(env, s)
            results[cap].append(one_step(qpos, qvel, params, jnp.asarray(a)))
            if cap == -1:
                nudged.append(one_step(qpos, qvel * (1 + 1e-6) + 1e-6, params, jnp.asarray(a)))

    def qpos_diff(x, y):
        return float(np.max(np.abs(np.asarray(x.data.qpos) - np.asarray(y.data.qpos))))

    bounds = [max(1e-5, 2 * qpos_diff(n, u)) for n, u in zip(nudged, results[-1])]
    assert sum(bound > 1e-5 for bound in bounds) <= 2  # round-off is small on (almost) every state
    for i, (uncapped, capped) in enumerate(zip(results[-1], results[default_cap])):
        assert not bool(capped.metrics["contact_cap_reached"]) and not bool(uncapped.metrics["contact_cap_reached"])
        assert qpos_diff(capped, uncapped) <= bounds[i], (i, qpos_diff(capped, uncapped), bounds[i])
    reached = [bool(r.metrics["contact_cap_reached"]) for r in results[2]]
    assert 0 < sum(reached) < len(reached)
    for i, (uncapped, capped, hit) in enumerate(zip(results[-1], results[2], reached)):
        if not hit:
            assert qpos_diff(capped, uncapped) <= bounds[i], (i, qpos_diff(capped, uncapped), bounds[i])
    assert max(qpos_diff(c, u) / b for u, c, hit, b in zip(results[-1], results[2], reached, bounds) if hit) > 10


def test_pair_cull_changes_nothing_until_reached():
    """MJX's broad-phase cull (``max_geom_pairs``) at 12 and at 1 against none, on relocate's 20 parity states.

    Where the flag stays False, no culled pair could touch, and the step agrees with the unculled one to float32
    round-off (the contacts are reordered); at 1 pair per group the fingers around the ball exceed it, the flag is
    set, and there a step differs.
    """
    task = "relocate"
    states, actions = _states(task)
    results = {}
    for max_pairs in (-1, 1, 12):
        env, one_step = _one_step_with(task, SimConfig(max_geom_pairs=max_pairs))
        results[max_pairs] = [one_step(*_ours(env, s), jnp.asarray(a)) for s, a in zip(states, actions)]
    assert not any(bool(r.metrics["contact_cap_reached"]) for r in results[-1])
    differences = {}
    for max_pairs in (1, 12):
        reached = [bool(r.metrics["contact_cap_reached"]) for r in results[max_pairs]]
        diffs = [float(np.max(np.abs(np.asarray(c.data.qpos) - np.asarray(u.data.qpos))))
                 for u, c in zip(results[-1], results[max_pairs])]
        assert all(diff < 1e-5 for diff, hit in zip(diffs, reached) if not hit), (max_pairs, diffs, reached)
        differences[max_pairs] = (reached, diffs)
    reached_12, _ = differences[12]
    assert not all(reached_12)  # the comparison above covered some states
    reached_1, diffs_1 = differences[1]
    assert any(reached_1) and max(d for d, hit in zip(diffs_1, reached_1) if hit) > 1e-4


@functools.cache
def _door_pushed_open():
    """One compiled program: 0.5 s of physics (250 substeps) with a 20 N m torque on the door hinge, no actions."""
    from mjx_irl.envs.hand import mjx

    env = make("door")
    hinge_dof = env.mj_model.jnt_dofadr[env.mj_model.joint("door_hinge").id]

    @jax.jit
    def push(qpos, qvel, params):
        model = env.task_model(params)
        data = env.make_data(qpos, qvel, params)
        data = data.replace(qfrc_applied=data.qfrc_applied.at[hinge_dof].set(20.0))
        data = jax.lax.fori_loop(0, 250, lambda _, d: mjx.step(model, d), data)
        return data.qpos

    return env, push


@pytest.mark.parametrize("latch", [0.0, 1.0, 1.6])
def test_door_stays_shut_until_the_latch_is_turned(latch):
    """A hinge torque that swings the unlatched door open barely moves it while the latch is closed.

    Reference (CPU MuJoCo, 2026-12-14): the hinge ends at 0.015 rad with the latch at 0, 0.065 at 1.0, and
    1.3-1.5 rad at 1.6. Without the latch-frame contact pair the door swung open at any latch angle, and a policy
    trained in MJX opened it there without turning the latch (0 % success in the reference env).
    """
    env, push = _door_pushed_open()
    ref = make_reference("door")
    latch_qpos = env.mj_model.jnt_qposadr[env.mj_model.joint("latch").id]
    hinge_qpos = env.mj_model.jnt_qposadr[env.mj_model.joint("door_hinge").id]
    hinge_dof = env.mj_model.jnt_dofadr[env.mj_model.joint("door_hinge").id]
    for seed in range(2):
        ref.reset(seed=seed)
        state = ref.get_env_state()
        state["qpos"] = state["qpos"].copy()
        state["qpos"][latch_qpos] = latch
        set_state(ref, state)
        model, data = ref.unwrapped.model, ref.unwrapped.data
        for _ in range(250):
            data.qfrc_applied[:] = 0.0
            data.qfrc_applied[hinge_dof] = 20.0
            mujoco.mj_step(model, data)
        ref_hinge = float(data.qpos[hinge_qpos])
        hinge = float(push(*_ours(env, state))[hinge_qpos])
        if latch < 1.5:  # held shut by the latch
            assert ref_hinge < 0.1 and hinge < 0.1, (seed, ref_hinge, hinge)
        else:  # unlatched: both swing most of the way
            assert ref_hinge > 1.0 and hinge > 1.0, (seed, ref_hinge, hinge)


def test_the_solver_option_reaches_the_compiled_model_and_newton_stays_the_default():
    """``SimConfig(solver="cg")`` is MuJoCo's CG solver in the model MJX is given; the default is the shipped
    Newton solver (the released experts need 16 CG iterations in MJX against 4 Newton ones: RESULTS.md)."""
    assert make("hammer").mj_model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    cg = make("hammer", SimConfig(solver="cg", solver_iterations=16)).mj_model.opt
    assert (cg.solver, cg.iterations) == (mujoco.mjtSolver.mjSOL_CG, 16)
    with pytest.raises(ValueError, match="solver must be 'newton' or 'cg'"):
        SimConfig(solver="pgs")


def test_unknown_task_lists_the_four():
    with pytest.raises(ValueError, match="hammer, door, pen, relocate"):
        make("hamer")


def test_bad_actions():
    env, _, _, _ = _pair("relocate")
    state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"shape \(30,\)"):
        env.step(state, jnp.zeros(29))
    with pytest.raises(ValueError, match=r"shape \(30,\)"):
        env.step(state, jnp.zeros((2, 30)))
    with pytest.raises(TypeError, match="floating"):
        env.step(state, jnp.zeros(30, jnp.int32))
    # NaN entries are replaced by the actuator mid-range (action 0) and flagged; the state stays finite and equals
    # the step with those entries set to 0.
    _, _, _, one_step = _pair("relocate")
    qpos, qvel = env.initial_qpos_qvel(state.info)
    params = {k: state.info[k] for k in ("obj_pos", "target_pos")}
    action = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, 30), jnp.float32)
    nan_action = action.at[3].set(jnp.nan)
    out_nan = one_step(qpos, qvel, params, nan_action)
    out_zero = one_step(qpos, qvel, params, action.at[3].set(0.0))
    assert bool(out_nan.info["nan_action"]) and not bool(out_zero.info["nan_action"])
    assert np.all(np.isfinite(np.asarray(out_nan.data.qpos)))
    np.testing.assert_array_equal(np.asarray(out_nan.data.qpos), np.asarray(out_zero.data.qpos))
