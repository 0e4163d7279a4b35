"""Rollouts as rerun recordings (.rrd): the humanoid's geometry, its motion, actions, rewards and the task.

Built columnar: every time series goes in with one `send_columns` call over the whole rollout (one chunk per
entity), the static MjModel geometry once per file, on a `step` sequence timeline and a `sim_time` one.

Threads: rerun-sdk 0.41 starts two OS threads per RecordingStream and frees them only when a dropped stream is
cleaned up as orphaned; `send_blueprint` makes a new blueprint stream per call and never frees it. So the
blueprint goes through ONE blueprint stream kept for the server's lifetime (re-logged into a fresh memory sink
per file), and each file gets a short-lived recording stream (its own recording id, so that two files opened
together stay two recordings) that is disconnected and cleaned up before `build` returns. One lock serialises
builds: the blueprint stream is shared and the orphan cleanup is process-wide. The load test checks that the
thread count does not grow.
"""

from __future__ import annotations

import json
import threading
import uuid
from dataclasses import dataclass

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import rerun_bindings
from rerun.recording_stream import RecordingStream

APPLICATION_ID = "bfm_rollout"
FLOOR_HALF_SIZE = 10.0  # m, for an infinite MuJoCo plane (size 0)
FLOOR_THICKNESS = 0.01  # m


@dataclass
class Trajectory:
    """What a rollout recorded, row t = after step t: qpos (T, nq), action (T, a), reward (T,) or None."""

    qpos: np.ndarray
    action: np.ndarray
    reward: np.ndarray | None
    task: dict
    summary: dict


def _xyzw(wxyz: np.ndarray) -> np.ndarray:
    return wxyz[..., [1, 2, 3, 0]]


def _rotate(wxyz: np.ndarray, vector: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    mujoco.mju_rotVecQuat(out, vector, wxyz)
    return out


class Recorder:
    """Turns trajectories of one MjModel into .rrd bytes; safe to call from several threads."""

    def __init__(self, model: mujoco.MjModel, control_dt: float, actuator_names: list[str] | None = None) -> None:
        self.model = model
        self.control_dt = control_dt
        self.body_names = [model.body(i).name for i in range(model.nbody)]
        self.actuator_names = actuator_names or [model.actuator(i).name for i in range(model.nu)]
        self._scratch = mujoco.MjData(model)
        self._lock = threading.Lock()
        self._blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="world", name="humanoid"),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="reward", name="reward"),
                    rrb.TimeSeriesView(origin="actions", name="actions"),
                    rrb.TextDocumentView(origin="task", name="task"),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )
        self._blueprint_stream: RecordingStream | None = None  # created on first use, kept until close()

    def close(self) -> None:
        with self._lock:
            if self._blueprint_stream is not None:
                self._blueprint_stream.disconnect()
                self._blueprint_stream = None
            rerun_bindings.flush_and_cleanup_orphaned_recordings()

    def build(self, trajectory: Trajectory) -> bytes:
        """The .rrd file of one rollout."""
        xpos, xquat = self._body_poses(trajectory.qpos)  # computed outside the lock: pure numpy/MuJoCo
        with self._lock:
            recording = RecordingStream(
                APPLICATION_ID,
                recording_id=f"rollout-{uuid.uuid4().hex[:12]}",
                make_default=False,
                make_thread_default=False,
            )
            stream = recording.binary_stream()
            try:
                rerun_bindings.send_blueprint(
                    self._blueprint_storage(), make_active=True, make_default=True, recording=recording.to_native()
                )
                self._log_static(recording, trajectory)
                self._log_series(recording, trajectory, xpos, xquat)
                data = bytes(stream.read(flush=True))
            finally:
                # Every reference must be gone before the cleanup, or this stream's threads outlive the call.
                recording.disconnect()
                del recording, stream
                rerun_bindings.flush_and_cleanup_orphaned_recordings()
        return data

    def _blueprint_storage(self):
        if self._blueprint_stream is None:
            self._blueprint_stream = RecordingStream._from_native(
                rerun_bindings.new_blueprint(
                    application_id=APPLICATION_ID, make_default=False, make_thread_default=False, default_enabled=True
                )
            )
        storage = rerun_bindings.memory_recording(self._blueprint_stream.to_native())
        self._blueprint_stream.set_time("blueprint", sequence=0)
        self._blueprint._log_to_stream(self._blueprint_stream)  # as Blueprint.save does, into this sink
        return storage

    def _body_poses(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, d = self.model, self._scratch
        xpos = np.empty((len(qpos), m.nbody, 3))
        xquat = np.empty((len(qpos), m.nbody, 4))
        with self._lock:  # the scratch MjData is shared
            for t, q in enumerate(qpos):
                d.qpos[:] = q
                mujoco.mj_kinematics(m, d)
                xpos[t], xquat[t] = d.xpos, d.xquat
        return xpos, xquat

    def _log_static(self, recording: RecordingStream, trajectory: Trajectory) -> None:
        m = self.model
        recording.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for g in range(m.ngeom):
            body = m.geom_bodyid[g]
            path = f"world/{self.body_names[body]}/geom_{m.geom(g).name or g}" if body else f"world/geom_{g}"
            shape = self._geom_archetype(g)
            if shape is not None:
                recording.log(path, shape, static=True)
        recording.log("actions", rr.SeriesLines(names=self.actuator_names), static=True)
        task = json.dumps(trajectory.task, indent=2, default=str)
        summary = json.dumps(trajectory.summary, indent=2)
        text = f"# Rollout task\n\n```json\n{task}\n```\n\n## Summary\n\n```json\n{summary}\n```\n"
        recording.log("task", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    def _geom_archetype(self, g: int):
        m = self.model
        rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
        color = (np.clip(rgba, 0, 1) * 255).astype(np.uint8)
        pos, quat, size = m.geom_pos[g], m.geom_quat[g], m.geom_size[g]
        kind = m.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            # MuJoCo's capsule is centred on its frame; rerun's starts at the origin and runs along +z.
            start = pos - _rotate(quat, np.array([0.0, 0.0, size[1]]))
            return rr.Capsules3D(
                lengths=[2 * size[1]], radii=[size[0]], translations=[start], quaternions=[_xyzw(quat)], colors=[color]
            )
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], centers=[pos], colors=[color], fill_mode="solid")
        if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            return rr.Ellipsoids3D(
                half_sizes=[size], centers=[pos], quaternions=[_xyzw(quat)], colors=[color], fill_mode="solid"
            )
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            return rr.Boxes3D(
                half_sizes=[size], centers=[pos], quaternions=[_xyzw(quat)], colors=[color], fill_mode="solid"
            )
        if kind == mujoco.mjtGeom.mjGEOM_PLANE:
            half = [size[0] or FLOOR_HALF_SIZE, size[1] or FLOOR_HALF_SIZE, FLOOR_THICKNESS / 2]
            return rr.Boxes3D(
                half_sizes=[half],
                centers=[pos - [0, 0, FLOOR_THICKNESS / 2]],
                colors=[[90, 110, 130, 255]],
                fill_mode="solid",
            )
        return None  # meshes and others: the suite humanoid has none

    def _log_series(
        self, recording: RecordingStream, trajectory: Trajectory, xpos: np.ndarray, xquat: np.ndarray
    ) -> None:
        steps = len(trajectory.qpos)
        indexes = [
            rr.TimeColumn("step", sequence=np.arange(steps)),
            rr.TimeColumn("sim_time", duration=(np.arange(steps) + 1) * self.control_dt),
        ]
        for body in range(1, self.model.nbody):
            rr.send_columns(
                f"world/{self.body_names[body]}",
                indexes=indexes,
                columns=rr.Transform3D.columns(translation=xpos[:, body], quaternion=_xyzw(xquat[:, body])),
                recording=recording,
            )
        actions = np.asarray(trajectory.action, dtype=np.float64)
        rr.send_columns(
            "actions",
            indexes=indexes,
            columns=rr.Scalars.columns(scalars=actions.reshape(-1)).partition([actions.shape[1]] * steps),
            recording=recording,
        )
        if trajectory.reward is not None:
            reward = np.asarray(trajectory.reward, dtype=np.float64)
            rr.send_columns(
                "reward/step", indexes=indexes, columns=rr.Scalars.columns(scalars=reward), recording=recording
            )
            rr.send_columns(
                "reward/return",
                indexes=indexes,
                columns=rr.Scalars.columns(scalars=np.cumsum(reward)),
                recording=recording,
            )
