"""The dm_control suite humanoid's MJCF (`humanoid.xml`, Apache-2.0), loaded with torque or PD actuators.

Units: metres, seconds, radians. 21 hinge joints under a free root (nq 28, nv 27), physics timestep 5 ms.
Under `pd` the suite's motors are replaced at load time (MjSpec) by MuJoCo position actuators on the same
joints (gains per motor of gear g: kp = 16 g, ankles 3 x that; kd = 0.1 g; torque clipped to +/- g).
"""

from __future__ import annotations

import functools
import importlib.util
import re
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np

PD_KP_PER_GEAR = 16.0  # kp / gear
PD_ANKLE_KP_FACTOR = 3.0  # ankles stiffer: they carry the whole stand
PD_KD_PER_GEAR = 0.1  # kd / gear


def suite_model_xml() -> str:
    """The suite's humanoid.xml with its includes inlined (read from the installed dm_control package).

    Read as files rather than through `dm_control.suite`, whose import initialises a rendering backend.
    """
    root = Path(importlib.util.find_spec("dm_control").origin).parent / "suite"
    assets = {f"./common/{p.name}": p.read_text() for p in (root / "common").glob("*.xml")}
    return _inline_includes((root / "humanoid.xml").read_text(), assets)


@functools.cache
def kinematic_model() -> mujoco.MjModel:
    """One shared, read-only suite model for pure kinematics (poses, clips): the actuation does not matter there."""
    return load_suite_model("torque")


def load_suite_model(actuation: Literal["torque", "pd"] = "torque") -> mujoco.MjModel:
    """The suite humanoid MjModel; under `pd` its motors become position actuators (see module docstring)."""
    xml = suite_model_xml()
    if actuation == "torque":
        return mujoco.MjModel.from_xml_string(xml)
    spec = mujoco.MjSpec.from_string(xml)
    to_rad = np.pi / 180 if spec.compiler.degree else 1.0  # spec ranges are as written in the XML
    joint_range = {j.name: to_rad * np.asarray(j.range, np.float64) for j in spec.joints if j.name != "root"}
    for act in spec.actuators:
        gear = float(act.gear[0])
        kp = PD_KP_PER_GEAR * gear * (PD_ANKLE_KP_FACTOR if "ankle" in act.target else 1.0)
        act.set_to_position(kp=kp, kv=PD_KD_PER_GEAR * gear)
        act.gear[0] = 1.0
        act.ctrllimited = 1
        act.ctrlrange = joint_range[act.target]
        act.forcelimited = 1
        act.forcerange = np.array([-gear, gear])
    return spec.compile()


def _inline_includes(text: str, assets: dict[str, str]) -> str:
    """The suite XML with its `<include file=...>` elements replaced by the files' contents."""
    for name, included in assets.items():
        body = re.sub(r"<!--.*?-->", "", included, flags=re.DOTALL)
        body = re.sub(r"^\s*<mujoco[^>]*>|</mujoco>\s*$", "", body.strip())
        text = text.replace(f'<include file="{name}"/>', body)
    return text
