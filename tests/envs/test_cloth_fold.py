"""Cloth Fold on the Nextage Open: cloth types and their draws, the area measure, grasps, state, demonstrations."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from stagegym.data import load
from stagegym.data.collect import collect
from stagegym.envs.nextage.cloth import TRAINED, TYPES, UNTRAINED
from stagegym.envs.nextage.cloth_fold import ClothFoldEnv
from stagegym.envs.nextage.teleop import AUTO, END, MANUAL

ENV_ID = "stagegym/ClothFold-v0"


def run_operator(env: ClothFoldEnv, seed: int, until: str | None = None, mistake: str | None = None, steps: int = 250):
    """Reset with ``seed`` and let the scripted operator act until its phase is ``until`` (or the episode ends)."""
    obs, info = env.reset(seed=seed)
    op = env.expert(mistake=mistake)
    actions = []
    for _ in range(steps):
        if until is not None and op.phase == until:
            break
        a = op.act(obs)
        actions.append(a)
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    return op, info, actions


def top_view_cloth_area(env: ClothFoldEnv, size: int = 240) -> float:
    """The cloth's area from a segmentation render of the orthographic top camera (m^2)."""
    m = env.model
    renderer = mujoco.Renderer(m, size, size)
    renderer.enable_segmentation_rendering()
    only_cloth = mujoco.MjvOption()
    only_cloth.geomgroup[:] = 0  # the arms over the table would hide part of it; flexes stay drawn
    renderer.update_scene(env.data, camera="top", scene_option=only_cloth)
    seg = renderer.render()
    renderer.close()
    extent = float(m.cam_fovy[m.camera("top").id])  # an orthographic camera's fovy is its height in metres
    cloth = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_FLEX)
    return float(cloth.sum()) * (extent / size) ** 2


def test_trained_and_untrained_cloths_never_mix_and_take_their_size():
    seen = {}
    for cloth in ("trained", "untrained"):
        env = ClothFoldEnv(cloth=cloth)
        kinds = set()
        for seed in range(12):
            env.reset(seed=seed)
            draw = env._draw
            kinds.add(TYPES[int(draw[0])].name)
            c = env.cloth.corner_positions()
            # grid order (-,-), (-,+), (+,-), (+,+): the first edge runs along the cloth's y size, the second along x
            assert np.linalg.norm(c[1] - c[0]) == pytest.approx(draw[2], abs=2e-3)
            assert np.linalg.norm(c[2] - c[0]) == pytest.approx(draw[1], abs=2e-3)
        seen[cloth] = kinds
    assert seen["trained"] <= set(TRAINED) and len(seen["trained"]) >= 2
    assert seen["untrained"] <= set(UNTRAINED) and len(seen["untrained"]) >= 2


def test_footprint_matches_the_top_camera_segmentation_before_and_after_a_fold():
    env = ClothFoldEnv()
    env.reset(seed=3)
    flat = env.cloth.footprint()
    assert flat == pytest.approx(float(np.prod(env._draw[1:3])), rel=0.06)
    assert flat == pytest.approx(top_view_cloth_area(env), rel=0.06)
    _, info, _ = run_operator(env, 3)
    assert info["is_success"]
    folded = env.cloth.footprint()
    assert folded == pytest.approx(top_view_cloth_area(env), rel=0.1)
    assert info["area_ratio"] == pytest.approx(folded / flat)
    assert 0.2 < info["area_ratio"] < 0.7 and info["area_changed"] == pytest.approx(1 - info["area_ratio"])


def test_pinch_holds_the_corner_and_lets_go_at_the_end():
    env = ClothFoldEnv()
    op, info, _ = run_operator(env, 1, until="carry")
    assert info["stage"] == 1 and info["grabbed"]
    held, corner = env._attached[op.hand], env.cloth.corners[op.corner]
    assert held >= 0 and np.abs(np.divmod(held, 11) - np.array(np.divmod(corner, 11))).max() <= 1  # the corner or a neighbour
    assert env.holding(op.hand)
    _, info, _ = run_operator(env, 1)
    assert info["is_success"] and (env._attached == -1).all() and not env.holding(0) and not env.holding(1)


def test_bad_cloth_and_grasp_are_refused_with_the_choices():
    with pytest.raises(ValueError, match="cloth='Z' is not one of .*'trained'.*'untrained'"):
        ClothFoldEnv(cloth="Z")
    with pytest.raises(ValueError, match=r"grasp='glue' is not one of \('friction', 'pinch'\)"):
        ClothFoldEnv(grasp="glue")


def test_state_restores_the_cloth_and_the_grasp_in_another_env():
    """A state mid-carry (cloth type, rest lengths, the pinched vertex) continues bit for bit in an env
    that was playing another cloth."""
    a = ClothFoldEnv(cloth="untrained")
    op, _, _ = run_operator(a, 2, until="carry")
    for _ in range(4):
        a.step(op.act(None))
    state = a.get_state()
    b = ClothFoldEnv(cloth="untrained")
    b.reset(seed=9)
    b.set_state(state)
    assert np.array_equal(b.model.flexedge_length0, a.model.flexedge_length0)
    assert np.array_equal(b.model.eq_obj2id, a.model.eq_obj2id)
    rng = np.random.default_rng(0)
    for _ in range(8):
        action = rng.uniform(-0.3, 0.3, 14).astype(np.float32)
        action[12:] = 1.0  # keep holding
        oa, ra, *_ , ia = a.step(action)
        ob, rb, *_ , ib = b.step(action)
        assert np.array_equal(oa, ob) and ra == rb and ia["area_ratio"] == ib["area_ratio"]


def test_demonstrations_record_the_teleoperation_levels(tmp_path):
    out = tmp_path / "fold.h5"
    collect(ENV_ID, episodes=1, negatives=0, out=out, width=32, height=32, noise=0.0, progress=False)
    ep = load(out)[0]
    assert ep.success and ep.commands is not None and len(ep.commands) == ep.num_steps
    levels = ep.commands.tolist()
    assert levels[0] == AUTO and levels[-1] == END and MANUAL in levels
    assert levels == sorted(levels)  # automatic, then manual, then END, never back
    assert ep.state.shape[1] == 44 and ep.pixels.shape[1:] == (32, 32, 3)


def test_head_camera_sees_the_cloth_and_the_hands():
    env = ClothFoldEnv()
    env.reset(seed=0)
    renderer = mujoco.Renderer(env.model, 64, 64)
    renderer.enable_segmentation_rendering()
    renderer.update_scene(env.data, camera="head")
    seg = renderer.render()
    renderer.close()
    cloth = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_FLEX)
    hands = np.isin(seg[..., 0], [env.model.geom(f"{s}_palm").id for s in "rl"]) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
    assert cloth.mean() > 0.1  # the first-person view looks down at the cloth on the table
    assert hands.any()


def test_friction_grasp_lifts_the_cloth_by_contact_alone():
    env = ClothFoldEnv(grasp="friction")
    obs, info = env.reset(seed=2)
    op = env.expert()
    for _ in range(40):  # the automatic grasp: until the hand holds the cloth up
        obs, _, _, _, info = env.step(op.act(obs))
        if info["grabbed"]:
            break
    assert info["grabbed"] and (env._attached == -1).all()  # no attachment: the fingertips' friction holds it
    held = env.held_vertices(op.hand)
    assert len(held) >= 2 and env.cloth.vertices()[held, 2].max() > 0.84 + 0.02
    # the fingertips touch the cloth in this mode only
    pads = {env.model.geom(f"{s}_pad_{p}").id for s in "rl" for p in "ab"}
    assert all(env.model.geom_contype[g] == 4 for g in pads)
    pinch = ClothFoldEnv()
    assert all(pinch.model.geom_contype[g] == 0 for g in pads)
    # the friction mode's contact model (an elliptic cone, stiff friction) is its own; pinch keeps the fast one
    assert env.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and env.model.opt.impratio == 50.0
    assert pinch.model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and pinch.model.opt.impratio == 1.0
    # and the fingertips alone carry the corner over and lay it down: the whole task, no attachment
    for _ in range(200):
        obs, _, terminated, truncated, info = env.step(op.act(obs))
        assert (env._attached == -1).all()
        if terminated or truncated:
            break
    assert info["folded"] and info["is_success"]


def test_disturbing_the_cloth_moves_it_lets_go_and_the_operator_can_fold_again():
    env = ClothFoldEnv()
    op, info, _ = run_operator(env, 6, until="carry")
    assert info["grabbed"]
    before = env.cloth.vertices().copy()
    env.disturb(shift=(0.03, -0.02), yaw=0.1)
    after = env.cloth.vertices()
    assert (env._attached == -1).all() and not env.holding(0) and not env.holding(1)
    moved = after[:, :2].mean(axis=0) - before[:, :2].mean(axis=0)
    assert np.allclose(moved, [0.03, -0.02], atol=1e-6)
    # edge lengths are kept: a rigid move on the table
    a, b = env.cloth.edges.T
    assert np.allclose(np.linalg.norm(after[a] - after[b], axis=1), np.linalg.norm(before[a] - before[b], axis=1), atol=1e-9)
    # a fresh operator (the paper's reiteration: start the motion again) folds the moved cloth
    op = env.expert()
    obs = env.observe()
    for _ in range(200):
        obs, _, term, trunc, info = env.step(op.act(obs))
        if term or trunc:
            break
    assert info["is_success"]


def test_retry_operator_misses_off_the_cloth_then_grasps_again_and_folds():
    from stagegym.envs.nextage.cloth_fold import FoldOperator

    env = ClothFoldEnv()
    folded = 0
    # the recovery itself must happen on every seed; the fold after it, like the plain operator's, can fail
    # now and then (its success rate, and which seeds fail, move with the CPU's floating point: 5 of 6 here)
    for seed in range(1000, 1006):
        obs, info = env.reset(seed=seed)
        op = FoldOperator(env, retry=1.0, seed=0)
        corner = env.cloth.corner_positions()[op.corner, :2]
        assert np.linalg.norm(op.aim - corner) > 0.03 and op.aim is not op.point  # the first aim is off the cloth
        grabbed_before_retry = False
        for _ in range(250):
            obs, _, term, trunc, info = env.step(op.act(obs))
            grabbed_before_retry |= info["grabbed"] and op.retries == 0
            if term or trunc:
                break
        assert op.retries == 1 and not grabbed_before_retry, seed
        assert info["grabbed"], seed  # the second grasp, at the corner, holds the cloth
        folded += bool(info["is_success"])
    assert folded >= 4, f"the retry operator folded {folded} of 6 cloths"
    # the plain operator is unchanged: retry 0 draws nothing more from its random stream
    env.reset(seed=1000)
    plain, again = FoldOperator(env, seed=3), FoldOperator(env, seed=3, retry=0.0)
    assert plain.aim is plain.point and np.array_equal(plain.point, again.point) and plain.speed == again.speed
    with pytest.raises(ValueError, match=r"retry is a share of episodes, in \[0, 1\]; got 1.5"):
        FoldOperator(env, retry=1.5)


def test_relay_operator_lays_short_lets_go_grasps_again_and_folds():
    from stagegym.envs.nextage.cloth_fold import FoldOperator

    env = ClothFoldEnv()
    obs, info = env.reset(seed=1000)
    op = FoldOperator(env, relay=1.0, seed=0)
    assert op.mistake_span is None and 0.55 <= op.short <= 0.8
    gap_at_release, steps = None, 0
    for steps in range(1, 251):
        before = op.phase
        obs, _, term, trunc, info = env.step(op.act(obs))
        if before == "lay" and op.phase == "release":
            gap_at_release = env.fold_gap()
            assert not info["folded"]  # laid short: not a fold yet
        if term or trunc:
            break
    assert gap_at_release > 0.2 and op.retries == 1 and op.short is None and info["is_success"]
    first, end = op.mistake_span
    assert 0 < first < end < steps  # the short carry, lay and release: after the grasp, before the re-grasp


def test_a_resumed_operator_carries_on_the_corner_held_and_folds():
    from stagegym.envs.nextage.cloth_fold import FoldOperator

    env = ClothFoldEnv()
    obs, info = env.reset(seed=1002)
    first = FoldOperator(env, seed=1002)
    while first.phase == "grab":  # one operator grasps a corner and starts the carry ...
        obs, _, _, _, info = env.step(first.act(obs))
    assert info["grabbed"] and len(env.held_vertices(first.hand))
    # ... another takes over from that state: same hand, same corner, carried on without opening the hand
    op = FoldOperator(env, seed=1009).resume()  # (folds on 10 of 10 seeds tried; this one with a gap of 0.11, the bar 0.2)
    assert (op.phase, op.hand, op.corner, op.opposite) == ("carry", first.hand, first.corner, first.opposite)
    assert op.teleop.closed[op.hand] and op.teleop.hand == op.hand
    opened = False
    for _ in range(200):
        obs, _, term, trunc, info = env.step(op.act(obs))
        opened |= op.phase == "carry" and not op.teleop.closed[op.hand]
        if term or trunc:
            break
    assert not opened and info["folded"] and info["is_success"]
    # a fresh episode: nothing held, nothing folded, so the operator grasps first; a folded cloth leaves END only
    env.reset(seed=1001)
    assert FoldOperator(env, seed=1).resume().phase == "grab"
    env.folded = lambda: True
    assert FoldOperator(env, seed=1).resume().phase == "end"
