"""sim.bodies: the root body of any MjModel, its drawable geoms, and body poses of many states."""

from __future__ import annotations

import mujoco
import numpy as np

import sim
from sim import bodies

NO_FREE_JOINT = """<mujoco><worldbody><geom type="plane" size="1 1 0.1"/>
  <body name="arm" pos="0 0 1"><joint type="hinge"/><geom type="box" size="0.1 0.2 0.3"/>
    <body name="hand" pos="0 0 0.5"><geom type="cylinder" size="0.05 0.1"/></body></body>
</worldbody></mujoco>"""


def test_root_is_the_free_joint_body_or_the_first_body():
    assert bodies.root_body(sim.make_backend({"id": "dmc_humanoid"}).model) == 1  # torso, the free joint's body
    model = mujoco.MjModel.from_xml_string(NO_FREE_JOINT)
    assert bodies.root_body(model) == model.body("arm").id


def test_geoms_keep_every_drawable_kind_with_its_body():
    model = mujoco.MjModel.from_xml_string(NO_FREE_JOINT)
    geoms = bodies.geoms(model)
    assert [(g.kind, g.body) for g in geoms] == [("plane", 0), ("box", 1), ("cylinder", 2)]
    np.testing.assert_allclose(geoms[1].size, [0.1, 0.2, 0.3])


def test_poses_of_many_states_are_those_of_each_state():
    backend = sim.make_backend({"id": "dmc_humanoid"})
    states = []
    for seed in range(3):
        backend.reset(seed=seed, init="random")
        states.append(backend.get_state()[0])
    poses = bodies.BodyPoses(backend.model)
    xpos, xquat = poses.many(np.array(states))
    for t, qpos in enumerate(states):
        data = mujoco.MjData(backend.model)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(backend.model, data)
        np.testing.assert_allclose(xpos[t], data.xpos[1:])
        np.testing.assert_allclose(xquat[t], data.xquat[1:])
    assert not np.allclose(xpos[0], xpos[1])  # different states, different poses
