"""Joint motor models: how much torque the PD servo may deliver (``env.motor``).

``peak`` (the paper's simulation, default): a constant clamp at table S2's peak torque (75, 75,
110 Nm), whatever the joint speed.

``envelope``: a torque-speed envelope of a voltage-limited DC motor. With the drive voltage at
its limit the torque a motor gives falls linearly with speed, ``tau = c (w0 - w)``; the line here
passes through table S2's rated operating point (rated torque 25 / 25 / 45 Nm at the rated
13 rad/s) and the peak (no-load) speed 19 rad/s, so ``c = tau_rated / (19 - 13)`` (4.2 / 4.2 /
7.5 Nm per rad/s), and is cut at the peak torque::

    driving (torque along the motion):   |tau| <= min(tau_peak, c (w0 - |w|))
    braking (torque against the motion): |tau| <= min(tau_peak, c (w0 + |w|))

For the hips the line reaches the peak torque only near standstill (79 Nm at 0 rad/s; 37.5 Nm at
10 rad/s); the knees keep 110 Nm up to 4.3 rad/s. Above 19 rad/s a driven joint can only brake.
The curve is ours: the maker publishes no torque-speed data; the straight line is the standard
DC-motor model (e.g. MuJoCo's dcmotor note, section 1.1), anchored at the figures the paper gives.

The clamp is MuJoCo's ``actuator_forcerange``, set from the joint velocities every
``update_ms`` physics steps (the physics runs ``mj_step`` in chunks of that many 1 ms steps), so
each env needs its own ``MjModel``. ``strength`` scales every limit (domain randomisation of the
motors: :mod:`melacli.env.randomize`).
"""

from __future__ import annotations

import mujoco
import numpy as np

from melacli.env import robot
from melacli.env.config import MotorConfig


def envelope_limits(
    vel: np.ndarray, peak: np.ndarray, slope: np.ndarray, no_load: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) torque bounds (Nm), each shaped like ``vel`` (rad/s), of the envelope.

    ``high = min(peak, slope (no_load - vel))``, ``low = -min(peak, slope (no_load + vel))``: a
    positive velocity takes torque from the positive (driving) side and gives it to the braking
    side, up to the peak.
    """
    high = np.minimum(peak, slope * (no_load - vel))
    low = -np.minimum(peak, slope * (no_load + vel))
    return low, np.maximum(high, low)


class MotorModel:
    """Advances one robot's physics under ``cfg`` (one per env; it may edit the env's model).

    Args:
        model: the env's own compiled model (its ``actuator_forcerange`` is rewritten).
        actuators: (12,) actuator ids in joint order; ``dofs``: (12,) their joints' dof ids.
        cfg: the motor config.
    """

    def __init__(
        self, model: mujoco.MjModel, actuators: np.ndarray, dofs: np.ndarray, cfg: MotorConfig
    ) -> None:
        self.model = model
        self.actuators = np.asarray(actuators)
        self.dofs = np.asarray(dofs)
        self.kind = cfg.model
        self.chunk = int(cfg.update_ms)
        self.peak = model.actuator_forcerange[self.actuators, 1].copy()
        """(12,) nominal peak torque (Nm) as the MJCF gives it."""
        self.no_load = robot.PEAK_SPEED_PER_JOINT.copy()
        self.slope = robot.RATED_TORQUE_PER_JOINT / (robot.PEAK_SPEED_PER_JOINT - robot.SPEED_LIMIT)
        self.strength = np.ones(len(self.actuators))
        self._range = model.actuator_forcerange  # a view: writes reach the model
        self.set_strength(self.strength)

    def set_strength(self, strength: np.ndarray | float) -> None:
        """Scale every torque limit by ``strength`` ((12,) or a scalar) from now on."""
        self.strength = np.broadcast_to(np.asarray(strength, np.float64), self.peak.shape).copy()
        lim = self.peak * self.strength
        self._range[self.actuators, 0] = -lim
        self._range[self.actuators, 1] = lim

    def limits(self, vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) torque bounds (12,) at joint velocities ``vel`` (12,) rad/s."""
        s = self.strength
        if self.kind == "peak":
            return -self.peak * s, self.peak * s
        return envelope_limits(vel, self.peak * s, self.slope * s, self.no_load)

    def advance(self, data: mujoco.MjData, nstep: int) -> None:
        """``nstep`` physics steps; under the envelope the clamp follows the joint speeds."""
        m = self.model
        if self.kind == "peak":
            mujoco.mj_step(m, data, nstep=nstep)
            return
        rng, acts, dofs = self._range, self.actuators, self.dofs
        peak, slope, w0 = self.peak * self.strength, self.slope * self.strength, self.no_load
        done = 0
        while done < nstep:
            k = min(self.chunk, nstep - done)
            low, high = envelope_limits(data.qvel[dofs], peak, slope, w0)
            rng[acts, 0] = low
            rng[acts, 1] = high
            mujoco.mj_step(m, data, nstep=k)
            done += k
