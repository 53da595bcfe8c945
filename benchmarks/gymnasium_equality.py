"""Whether biped-bench's MuJoCo Hopper and Walker2d are Gymnasium's Hopper-v5 and Walker2d-v5.

Two comparisons per robot, at backend level:

1. The compiled models: body masses, world-frame centres of mass and inertias (the body frames
   differ by design: a URDF link's frame sits on its joint's axis), joint ranges and limits,
   damping, armature, geom sizes, world positions, friction, solref, solimp, margin, condim,
   contype/conaffinity (and the geom pairs they let collide), the option's timestep, integrator
   and gravity.
2. A rollout: ``gymnasium.make(ENV, reset_noise_scale=0)`` and biped-bench's backend
   (``load_robot(name).spec`` with ``robot.physics_for("mujoco")``) driven by the same seeded
   random actions (torque = gear * action, gear the URDF joint's effort), both reset to
   ``robot.init_q`` at rest whenever Gymnasium's env terminates or truncates; qpos, qvel and the
   contact flags compared at every control step.

    python benchmarks/gymnasium_equality.py --steps 1000 --out out/gymnasium-equality

Measured (MuJoCo 4.0.1, Gymnasium 1.4.0, seed 0, 1,000 steps; 48 and 46 resets): qpos within
5e-16 (Hopper) and 6e-14 (Walker2d), qvel within 8e-15 and 1.3e-12, data.contact the same at
every step; mass matrices within 4e-15. The models differ only in what cannot matter or is
rounding: per-geom friction (Gymnasium's 0.9 robot geoms on a 1.0 floor, ours 1.0 on 1.0:
every link-floor pair the same, as MuJoCo takes the larger), torsional and rolling friction
(unused at condim 3), the floor's contype (the colliding pairs are the same), the URDF's root
sliders limited at +-1000 m (never reached), and body frames (a URDF link's frame sits on its
joint: world positions agree within 3e-17 m, inertias within 6e-16 kg m^2). That last rounding
is what grows: with --no-reset, through 8 s of tumbling, Hopper stays within 3e-10 but
Walker2d's chaotic falls amplify it about tenfold per 100 steps, to 1e-6 by step 700 and 0.35 m
by step 1000; between Gymnasium's resets (episodes of about 20 steps with random actions) it
stays below 1e-12.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import gymnasium
import mujoco
import numpy as np

from biped_bench.backends import make_backend
from biped_bench.backends.base import PhysicsConfig
from biped_bench.model.robots import load_robot

ENVS = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5"}
TOLERANCE = 1e-6
FIELDS = ("robot", "comparison", "quantity", "max_abs_diff", "within_1e-6", "note")


def make_pair(robot_name: str):
    """Gymnasium's env (reset, no noise) and biped-bench's MuJoCo backend of the same robot, at init_q."""
    robot = load_robot(robot_name)
    env = gymnasium.make(ENVS[robot_name], reset_noise_scale=0.0)
    env.reset(seed=0)
    backend = make_backend("mujoco", robot.spec, PhysicsConfig.from_dict(robot.physics_for("mujoco")))
    backend.set_state(np.array(robot.init_q), np.zeros(robot.spec.n_dof))
    return robot, env, backend


def _world_inertia(model: mujoco.MjModel, data: mujoco.MjData, body: int) -> np.ndarray:
    """A body's inertia about its COM in world axes (kg m^2), at the data's pose."""
    rot = data.ximat[body].reshape(3, 3)
    return rot @ np.diag(model.body_inertia[body]) @ rot.T


def _collision_pairs(model: mujoco.MjModel) -> set[tuple[str, str]]:
    """The geom pairs MuJoCo's filters let collide: contype/conaffinity, and no parent-child pair."""
    pairs = set()
    for a in range(model.ngeom):
        for b in range(a + 1, model.ngeom):
            ba, bb = model.geom_bodyid[a], model.geom_bodyid[b]
            if ba == bb or not (model.geom_contype[a] & model.geom_conaffinity[b]
                                or model.geom_contype[b] & model.geom_conaffinity[a]):
                continue
            pa, pb = model.body_parentid[ba], model.body_parentid[bb]
            if (pa == bb and bb != 0) or (pb == ba and ba != 0):  # filterparent (the world excepted)
                continue
            pairs.add(tuple(sorted((model.geom(a).name, model.geom(b).name))))  # type: ignore[arg-type]
    return pairs


def _diff(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float)))) if np.size(a) else 0.0


def compare_models(robot_name: str) -> list[dict[str, object]]:
    """One row per compiled-model quantity: the largest difference between Gymnasium's and ours."""
    robot, env, backend = make_pair(robot_name)
    gm, gd = env.unwrapped.model, env.unwrapped.data
    bm, bd = backend.model, backend.data
    mujoco.mj_forward(gm, gd)
    bodies = [gm.body(i).name for i in range(1, gm.nbody)]
    joints = [gm.joint(i).name for i in range(gm.njnt)]
    geoms = [gm.geom(i).name for i in range(gm.ngeom)]
    pick = {"body": (bodies, lambda m, n: m.body(n).id), "joint": (joints, lambda m, n: m.joint(n).id),
            "geom": (geoms, lambda m, n: m.geom(n).id)}

    def both(kind: str, get) -> tuple[np.ndarray, np.ndarray]:
        names, index = pick[kind]
        return (np.array([get(gm, gd, index(gm, n)) for n in names]),
                np.array([get(bm, bd, index(bm, n)) for n in names]))

    rows: list[tuple[str, tuple[np.ndarray, np.ndarray], str]] = [
        ("body tree (parent of each body)", both("body", lambda m, d, i: m.body_parentid[i]), ""),
        ("body mass (kg)", both("body", lambda m, d, i: m.body_mass[i]), ""),
        ("body COM, world (m)", both("body", lambda m, d, i: d.xipos[i]), "at init_q"),
        ("body inertia, world axes (kg m^2)", both("body", lambda m, d, i: _world_inertia(m, d, i)), ""),
        ("joint qpos address", both("joint", lambda m, d, i: m.jnt_qposadr[i]), ""),
        ("joint axis, world", both("joint", lambda m, d, i: d.xaxis[i]), ""),
        ("joint anchor, world (m)", both("joint", lambda m, d, i: d.xanchor[i]), "sliders' anchors are immaterial"),
        ("joint limited", both("joint", lambda m, d, i: m.jnt_limited[i]), "URDF's root sliders: +-1000 m"),
        ("joint range (rad; joints Gymnasium limits)",
         both("joint", lambda m, d, i: m.jnt_range[i] * gm.jnt_limited[gm.joint(m.joint(i).name).id]), ""),
        ("joint solref_limit, solimp_limit", both("joint", lambda m, d, i: np.r_[m.jnt_solref[i], m.jnt_solimp[i]]), ""),
        ("dof damping", both("joint", lambda m, d, i: m.dof_damping[m.jnt_dofadr[i]]), ""),
        ("dof armature", both("joint", lambda m, d, i: m.dof_armature[m.jnt_dofadr[i]]), ""),
        ("geom size (m)", both("geom", lambda m, d, i: m.geom_size[i] * (m.geom_type[i] != 0)), "plane size immaterial"),
        ("geom position, world (m)", both("geom", lambda m, d, i: d.geom_xpos[i]), ""),
        ("geom axis, world", both("geom", lambda m, d, i: d.geom_xmat[i].reshape(3, 3)[:, 2]), ""),
        ("geom sliding friction", both("geom", lambda m, d, i: m.geom_friction[i, 0]), "per geom; pairs below"),
        ("geom torsional, rolling friction", both("geom", lambda m, d, i: m.geom_friction[i, 1:]), "unused at condim 3"),
        ("geom solref", both("geom", lambda m, d, i: m.geom_solref[i]), ""),
        ("geom solimp", both("geom", lambda m, d, i: m.geom_solimp[i]), ""),
        ("geom margin (m)", both("geom", lambda m, d, i: m.geom_margin[i]), ""),
        ("geom condim", both("geom", lambda m, d, i: m.geom_condim[i]), ""),
        ("geom contype, conaffinity", both("geom", lambda m, d, i: [m.geom_contype[i], m.geom_conaffinity[i]]),
         "per geom; the pairs they allow below"),
        ("option timestep (s)", (np.array(gm.opt.timestep), np.array(bm.opt.timestep)), ""),
        ("option integrator", (np.array(gm.opt.integrator), np.array(bm.opt.integrator)), ""),
        ("option gravity (m/s^2)", (gm.opt.gravity.copy(), bm.opt.gravity.copy()), ""),
    ]
    out = [_row(robot_name, "model", q, _diff(*ab), note) for q, ab, note in rows]
    out.extend(_pair_rows(robot_name, robot, gm, bm))
    env.close()
    backend.close()
    return out


def _pair_rows(robot_name: str, robot, gm: mujoco.MjModel, bm: mujoco.MjModel) -> list[dict[str, object]]:
    """The collision pairs and each link-floor pair's friction (MuJoCo takes the larger geom's)."""
    g_pairs, b_pairs = _collision_pairs(gm), _collision_pairs(bm)
    rows = [_row(robot_name, "model", "colliding geom pairs", float(len(g_pairs ^ b_pairs)),
                 f"{len(g_pairs)} pairs; differing: {sorted(g_pairs ^ b_pairs)}")]
    floor_g, floor_b = gm.geom("floor").id, bm.geom("floor").id
    mu = [(max(gm.geom_friction[g, 0], gm.geom_friction[floor_g, 0]),
           max(bm.geom_friction[bm.geom(gm.geom(g).name).id, 0], bm.geom_friction[floor_b, 0]))
          for g in range(gm.ngeom) if g != floor_g]
    rows.append(_row(robot_name, "model", "link-floor pair friction", _diff(*zip(*mu)), "max(geom, floor)"))
    return rows


def _row(robot: str, comparison: str, quantity: str, diff: float, note: str = "") -> dict[str, object]:
    return {"robot": robot, "comparison": comparison, "quantity": quantity, "max_abs_diff": f"{diff:.3g}",
            "within_1e-6": diff <= TOLERANCE, "note": note}


def _gym_contacts(model: mujoco.MjModel, data: mujoco.MjData, links: tuple[str, ...]) -> np.ndarray:
    """1 for each link one of whose geoms has a contact with the floor in Gymnasium's data."""
    floor = model.geom("floor").id
    touching = {int(model.geom_bodyid[g]) for c in data.contact[:data.ncon]
                for g in (c.geom1, c.geom2) if floor in (c.geom1, c.geom2) and g != floor}
    return np.array([float(model.body(link).id in touching) for link in links])


def rollout(robot_name: str, steps: int, seed: int = 0, reset: bool = True) -> dict[str, float]:
    """Both models driven by the same seeded random actions for ``steps`` control steps: the
    largest qpos and qvel differences, the steps whose contact flags differ, and the resets
    (``reset`` False: none, both go on through falls, where Gymnasium's env would end)."""
    robot, env, backend = make_pair(robot_name)
    spec, data = robot.spec, env.unwrapped.data
    gear = np.array([spec.joints[j].effort for j in spec.actuated_joints])
    rng = np.random.default_rng(seed)
    q0, qd0 = np.array(robot.init_q), np.zeros(spec.n_dof)
    worst = {"qpos": 0.0, "qvel": 0.0, "contact_list": 0.0, "sensor": 0.0, "resets": 0.0}
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, len(gear))
        _, _, terminated, truncated, _ = env.step(action)
        backend.step(gear * action)
        q, qd, contacts = backend.read()
        worst["qpos"] = max(worst["qpos"], _diff(q, data.qpos))
        worst["qvel"] = max(worst["qvel"], _diff(qd, data.qvel))
        theirs = _gym_contacts(env.unwrapped.model, data, spec.contact_links)
        ours = _gym_contacts(backend.model, backend.data, spec.contact_links)
        worst["contact_list"] += float(data.ncon != backend.data.ncon or np.any(ours != theirs))
        worst["sensor"] += float(np.any(contacts != theirs))
        if reset and (terminated or truncated):
            env.reset()  # reset_noise_scale=0: exactly init_qpos (= init_q), at rest
            backend.set_state(q0, qd0)
            worst["resets"] += 1
    env.close()
    backend.close()
    return worst


def rollout_rows(robot_name: str, steps: int, seed: int, reset: bool = True) -> list[dict[str, object]]:
    result = rollout(robot_name, steps, seed, reset)
    note = f"{steps} steps, seed {seed}, {int(result['resets'])} resets" + ("" if reset else " (none asked)")
    return [_row(robot_name, "rollout", "qpos (max over steps)", result["qpos"], note),
            _row(robot_name, "rollout", "qvel (max over steps)", result["qvel"], note),
            _row(robot_name, "rollout", "steps with data.contact differing", result["contact_list"],
                 "number of contacts, or which contact links touch the floor"),
            # RK4 finds contacts again at each of its 4 stages (data.contact: the last stage's), while
            # sensors are evaluated once, at the step's start: read()'s flags are one physics step older.
            _row(robot_name, "timing", "steps with read()'s contacts != data.contact", result["sensor"],
                 "RK4 finds contacts at each stage; sensors once, at the last step's start")]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", nargs="+", default=list(ENVS), choices=list(ENVS))
    parser.add_argument("--steps", type=int, default=1000, help="control steps of the rollout")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random actions")
    parser.add_argument("--no-reset", action="store_true",
                        help="never reset: go on through falls (Gymnasium's env warns that it has terminated)")
    parser.add_argument("--out", type=Path, default=Path("out/gymnasium-equality"), help="folder for equality.csv")
    args = parser.parse_args(argv)
    rows = []
    for name in args.robots:
        rows += compare_models(name) + rollout_rows(name, args.steps, args.seed, not args.no_reset)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "equality.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    for row in rows:
        print(f"{row['robot']:9} {row['comparison']:8} {row['quantity']:38} {row['max_abs_diff']:>10}  {row['note']}")
    print(f"wrote {path}")
    return 0 if all(r["within_1e-6"] for r in rows if r["comparison"] == "rollout") else 1


if __name__ == "__main__":
    sys.exit(main())
