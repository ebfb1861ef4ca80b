"""The simulated arm: PyBullet physics with position-controlled joint motors, gravity on.

This is the stand-in for the real drives, so the measured state comes from physics: each joint
is a POSITION_CONTROL motor whose force limit is the URDF's effort limit and whose speed limit
is the URDF's velocity limit, stepped at a fixed physics rate (240 Hz by default) several
times per control period. Tracking lag and settling come out of the dynamics, never from
copying the command into the state. Optional measurement noise and command lag (a delay
line) make the servo less ideal; both are seeded so a run repeats exactly.

Lifecycle as a servo: INACTIVE = servo OFF with the holding brake on (each joint held by a
zero-speed motor up to its effort limit); ACTIVE = servo ON, following position commands.
The physics clock advances in ``read(time_s)`` up to ``time_s``, so the run loop's time base
is the simulated time. Radians and seconds throughout; the URDF is in metres.

Gripper: ``attach_payload`` hangs a box level below the tool point (it turns with joint 1, as a
palletizer's tool does); its weight acts on the tool at every physics step and the box body
follows it, until ``release_payload`` leaves it where it is. Boxes are visual only (no contacts).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.base import ConfigurationError, Driver, DriverError, JointCommand, JointState
from drivers.native_output import suppress_native_output

with suppress_native_output():
    import pybullet
    from pybullet_utils import bullet_client


@dataclass(kw_only=True)
class SimDriver(Driver):
    """PyBullet joints under motor control; ``urdf_path`` is required (drivers skip twin)."""

    urdf_path: Path | str | None = None
    initial_position_rad: np.ndarray | None = None
    physics_step_s: float = 1.0 / 240.0
    position_gain: float = 0.3
    velocity_gain: float = 1.0
    noise_rad: float = 0.0
    lag_s: float = 0.0
    seed: int = 0
    in_position_tol_rad: float = 1e-4
    gui: bool = False

    kind: str = field(default="sim", init=False)
    sim_time_s: float = field(default=0.0, init=False)
    steps: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self._client: bullet_client.BulletClient | None = None
        self._body = -1
        self._joints: list[int] = []
        self._force_nm = np.zeros(len(self.joint_names))
        self._max_speed_rad_s = np.zeros(len(self.joint_names))
        self._pending: deque[tuple[float, float, JointCommand]] = deque()  # (arrival, lead, cmd)
        self._target: JointCommand | None = None
        self._target_time_s = 0.0
        self._rng = np.random.default_rng(self.seed)
        self._tool = -1
        self._payload: tuple[int, float, float] | None = None  # (body, hang + half height, kg)

    # ---------------------------------------------------------------- gripper
    def attach_payload(
        self, size_m: tuple[float, float, float], hang_m: float, mass_kg: float
    ) -> None:
        """Grip a box (radial, tangential, height) whose top face is ``hang_m`` below the tool."""
        client = self._require_client()
        half = [v / 2.0 for v in size_m]
        shape = client.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=half, rgbaColor=[0.8, 0.6, 0.3, 1.0]
        )
        body = client.createMultiBody(0, -1, shape, [0, 0, 0])
        self._payload = (body, hang_m + half[2], mass_kg)
        self._follow_payload()

    def release_payload(self) -> None:
        """Open the gripper: the box stays where it is."""
        if self._payload is not None:
            self._follow_payload()
            self._payload = None

    def _follow_payload(self, *, weigh: bool = True) -> None:
        """Put the carried box below the tool (level, yawed with joint 1); with ``weigh``,
        apply its weight for the next physics step."""
        if self._payload is None:
            return
        client = self._require_client()
        body, drop_m, _ = self._payload
        tool = client.getLinkState(self._body, self._tool, computeForwardKinematics=True)[4]
        yaw = client.getJointState(self._body, self._joints[0])[0]
        centre = [tool[0], tool[1], tool[2] - drop_m]
        client.resetBasePositionAndOrientation(
            body, centre, client.getQuaternionFromEuler([0.0, 0.0, yaw])
        )
        if weigh:
            self._weigh_payload(tool)

    def _weigh_payload(self, tool: Sequence[float] | None = None) -> None:
        """The carried box's weight at the tool point, for the next physics step (PyBullet
        clears external forces after each)."""
        if self._payload is None:
            return
        client = self._require_client()
        if tool is None:
            tool = client.getLinkState(self._body, self._tool, computeForwardKinematics=True)[4]
        client.applyExternalForce(
            self._body,
            self._tool,
            [0.0, 0.0, -9.81 * self._payload[2]],
            list(tool),
            pybullet.WORLD_FRAME,
        )

    # ---------------------------------------------------------------- lifecycle hooks
    def _on_configure(self) -> None:
        if self.physics_step_s <= 0 or self.noise_rad < 0 or self.lag_s < 0:
            raise ConfigurationError(
                "sim driver needs physics_step_s > 0, noise_rad >= 0 and lag_s >= 0"
            )
        path = Path(self.urdf_path) if self.urdf_path is not None else None
        if path is None or not path.is_file():
            raise ConfigurationError(f"sim driver: URDF not found: {self.urdf_path}")
        mode = pybullet.GUI if self.gui else pybullet.DIRECT
        with suppress_native_output():
            client = bullet_client.BulletClient(connection_mode=mode)
            try:
                body = client.loadURDF(
                    str(path),
                    useFixedBase=True,
                    flags=pybullet.URDF_USE_INERTIA_FROM_FILE | pybullet.URDF_USE_IMPLICIT_CYLINDER,
                )
            except pybullet.error as exc:
                client.disconnect()
                raise ConfigurationError(f"sim driver: cannot load {path}: {exc}") from None
        self._client, self._body = client, body
        client.setGravity(0, 0, -9.81)
        client.setTimeStep(self.physics_step_s)
        self._bind_joints()
        start = self._initial_position()
        for j, q in zip(self._joints, start, strict=True):
            client.resetJointState(body, j, float(q), 0.0)
        self.sim_time_s, self.steps = 0.0, 0
        self._pending.clear()
        self._target = None
        self._payload = None
        self._rng = np.random.default_rng(self.seed)
        self._brake()

    def _bind_joints(self) -> None:
        """Find the named joints; take force and speed limits from the URDF's <limit>."""
        assert self._client is not None
        by_name = {}
        for i in range(self._client.getNumJoints(self._body)):
            info = self._client.getJointInfo(self._body, i)
            by_name[info[1].decode()] = (i, float(info[10]), float(info[11]))
        missing = [n for n in self.joint_names if n not in by_name]
        if missing:
            self._disconnect()
            raise ConfigurationError(f"sim driver: joints {missing} not in {self.urdf_path}")
        self._joints = [by_name[n][0] for n in self.joint_names]
        self._tool = self._client.getNumJoints(self._body) - 1  # the URDF's last link: tool0
        self._force_nm = np.array([by_name[n][1] for n in self.joint_names])
        self._max_speed_rad_s = np.array([by_name[n][2] for n in self.joint_names])
        if np.any(self._force_nm <= 0) or np.any(self._max_speed_rad_s <= 0):
            self._disconnect()
            raise ConfigurationError(
                f"sim driver: {self.urdf_path} needs positive effort and velocity limits"
            )

    def _initial_position(self) -> np.ndarray:
        lo, hi = self.limits.lower_rad, self.limits.upper_rad
        if self.initial_position_rad is None:
            return 0.5 * (lo + hi)
        q = np.asarray(self.initial_position_rad, dtype=float)
        if q.shape != lo.shape or np.any(q < lo - 1e-9) or np.any(q > hi + 1e-9):
            self._disconnect()
            raise ConfigurationError(f"sim driver: initial position {q} outside the joint limits")
        return np.clip(q, lo, hi)

    def _on_activate(self) -> None:
        held = self._measure()[0]
        self._target = JointCommand(held, np.zeros_like(held))
        self._target_time_s = self.sim_time_s
        self._pending.clear()

    def _on_read(self, time_s: float, period_s: float) -> JointState:
        self._advance_to(time_s)
        q, v, tau = self._measure()
        following = None
        in_position = None
        if self._target is not None:
            following = self._aim(self._target, self.sim_time_s)[0] - q
            in_position = bool(np.all(np.abs(following) <= self.in_position_tol_rad))
        if self.noise_rad > 0:
            q = q + self._rng.normal(0.0, self.noise_rad, size=q.shape)
        return JointState(
            position_rad=q,
            stamp_s=self.sim_time_s,
            velocity_rad_s=v,
            effort_nm=tau,
            following_error_rad=following,
            in_position=in_position,
        )

    def _on_write(self, command: JointCommand, time_s: float, period_s: float) -> None:
        """Queue a set-point meant for one period after it arrives (arriving after the lag)."""
        self._pending.append((self.sim_time_s + self.lag_s, period_s, command))
        self._release_due()

    def _on_deactivate(self) -> None:
        """Servo stop (hold where the arm is), then servo OFF with the brake on."""
        self._pending.clear()
        self._target = None
        if self._client is not None:
            self._brake()

    def _on_cleanup(self) -> None:
        self._disconnect()

    # ---------------------------------------------------------------- physics
    def _advance_to(self, time_s: float) -> None:
        """Step the physics until the simulated clock reaches time_s (never backwards)."""
        client = self._require_client()
        n = int(np.floor((time_s - self.sim_time_s) / self.physics_step_s + 1e-9))
        for _ in range(max(0, n)):
            self._release_due()
            if self._target is not None:
                self._apply(self._target, self.sim_time_s)
            self._weigh_payload()
            client.stepSimulation()
            self.steps += 1
            self.sim_time_s = self.steps * self.physics_step_s
        if n > 0:  # the visual box where the tool is now (it has no contacts)
            self._follow_payload(weigh=False)

    def _release_due(self) -> None:
        """Take every delayed command whose time has come (the servo's lag)."""
        while self._pending and self._pending[0][0] <= self.sim_time_s + 1e-12:
            arrival_s, lead_s, self._target = self._pending.popleft()
            self._target_time_s = arrival_s + lead_s

    def _aim(self, command: JointCommand, at_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Where the servo aims at time ``at_s``: the set-point moved along its velocity.

        Like a cyclic-synchronous servo, the drive interpolates between set-points: it aims at
        ``position + velocity · (at_s − set-point time)``, inside the joint limits.
        """
        n = len(self._joints)
        velocity = (
            np.zeros(n) if command.velocity_rad_s is None else np.asarray(command.velocity_rad_s)
        )
        position = np.asarray(command.position_rad) + velocity * (at_s - self._target_time_s)
        inside = np.minimum(np.maximum(position, self.limits.lower_rad), self.limits.upper_rad)
        return inside, velocity

    def _apply(self, command: JointCommand, at_s: float) -> None:
        """Motor targets for the physics step starting at ``at_s``."""
        motor = self._require_client().setJointMotorControl2
        position, velocity = self._aim(command, at_s)
        for k, j in enumerate(self._joints):
            motor(
                self._body,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=float(position[k]),
                targetVelocity=float(velocity[k]),
                positionGain=self.position_gain,
                velocityGain=self.velocity_gain,
                force=float(self._force_nm[k]),
                maxVelocity=float(self._max_speed_rad_s[k]),
            )

    def _brake(self) -> None:
        """Servo OFF: a holding brake, modelled as a zero-speed motor up to the effort limit."""
        client = self._require_client()
        client.setJointMotorControlArray(
            self._body,
            self._joints,
            pybullet.VELOCITY_CONTROL,
            targetVelocities=[0.0] * len(self._joints),
            forces=self._force_nm.tolist(),
        )

    def _measure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        states = self._require_client().getJointStates(self._body, self._joints)
        q = np.array([s[0] for s in states])
        v = np.array([s[1] for s in states])
        tau = np.array([s[3] for s in states])
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            self._brake()
            raise DriverError(f"sim driver: physics diverged (q={q}, v={v})")
        return q, v, tau

    def _require_client(self) -> bullet_client.BulletClient:
        if self._client is None:
            raise DriverError("sim driver: no physics client")
        return self._client

    def _disconnect(self) -> None:
        if self._client is not None:
            self._client.disconnect()
            self._client = None
