"""Tests of the simulated robots: the delay line (Sec. VII-B) and the dynamic arm (Sec. VI-A)."""

import numpy as np
import pinocchio as pin
import pytest

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.simulated_robot import DelayLineRobot, DynamicRobot

TAU = 0.1
PERIOD = 0.008  # 125 Hz streaming


class _SampleArm:
    """Pinocchio's 6-joint sample manipulator behind the RobotModel dynamics interface."""

    def __init__(self) -> None:
        self.model = pin.buildSampleModelManipulator()
        self.data = self.model.createData()
        self.n = self.model.nv

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        upper = np.triu(pin.crba(self.model, self.data, q))
        return upper + np.triu(upper, 1).T

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return pin.aba(self.model, self.data, q, v, tau).copy()


Q0 = np.array([0.0, 0.5, 0.5, 0.0, 0.5, 0.0])  # a pose where gravity loads every joint


# --- DelayLineRobot ------------------------------------------------------------------------

def test_delay_line_returns_the_command_sent_tau_earlier() -> None:
    """State at t = command sent at t − τ, exactly; zero-order hold in between."""
    rng = np.random.default_rng(0)
    q0 = np.array([0.1, -0.2, 0.3])
    robot = DelayLineRobot(TAU, q0, max_rate_hz=125.0)
    stamps = 3.0 + PERIOD * np.arange(200)
    cmds = rng.normal(size=(200, 3))
    vels = rng.normal(size=(200, 3))
    q, v = robot.state(stamps[0])
    np.testing.assert_array_equal(q, q0)
    np.testing.assert_array_equal(v, np.zeros(3))
    for k, (t, qc, vc) in enumerate(zip(stamps, cmds, vels)):
        robot.command(t, qc, vc)
        if t - TAU < stamps[0] - 1e-6:
            q, v = robot.state(t)
            np.testing.assert_array_equal(q, q0)  # nothing has taken effect yet
            continue
        j = int(np.searchsorted(stamps, t - TAU + 1e-9, side='right')) - 1
        q, v = robot.state(t)
        np.testing.assert_array_equal(q, cmds[j])
        np.testing.assert_array_equal(v, vels[j])
        q, v = robot.state(stamps[k - 12] + TAU)  # exactly τ after an earlier command
        np.testing.assert_array_equal(q, cmds[k - 12])
        q, _ = robot.state(stamps[k - 12] + TAU + 0.5 * PERIOD)  # held until the next
        np.testing.assert_array_equal(q, cmds[k - 12])


def test_delay_line_holds_last_position_when_commands_stop() -> None:
    """After the stream stops the robot stays at the last command, at rest."""
    robot = DelayLineRobot(TAU, np.zeros(2), max_rate_hz=125.0)
    for k in range(50):
        t = k * PERIOD
        robot.command(t, [t, -t], [1.0, -1.0])
    last = 49 * PERIOD
    q, v = robot.state(last + TAU)
    np.testing.assert_array_equal(q, [last, -last])
    np.testing.assert_array_equal(v, [1.0, -1.0])  # the last command, just taking effect
    for later in (last + TAU + 0.1, last + 10.0):
        q, v = robot.state(later)
        np.testing.assert_array_equal(q, [last, -last])
        np.testing.assert_array_equal(v, [0.0, 0.0])


def test_delay_line_velocity_from_positions_when_not_given() -> None:
    """Without v_cmd the velocity is the backward difference of the commanded positions."""
    robot = DelayLineRobot(0.0, np.zeros(1))
    robot.command(0.0, [0.0])
    robot.command(0.01, [0.02])
    q, v = robot.state(0.01)
    assert q[0] == 0.02
    assert v[0] == pytest.approx(2.0)


def test_delay_line_refuses_an_overwritten_command() -> None:
    """Commands faster than max_rate_hz lose history; asking for it raises, not guesses."""
    robot = DelayLineRobot(TAU, np.zeros(1), max_rate_hz=10.0)
    for k in range(100):
        robot.command(k * 0.001, [float(k)])
    with pytest.raises(ValueError, match='max_rate_hz'):
        robot.state(0.099 + TAU - 0.05)


@pytest.mark.parametrize('args', [(-0.1, [0.0]), (0.1, []), (0.1, [np.nan]), (0.1, [0.0], 0.0)])
def test_delay_line_bad_arguments(args: tuple) -> None:
    """Negative delay, empty or NaN q0 and a zero rate raise ConfigError."""
    with pytest.raises(ConfigError):
        DelayLineRobot(*args)


def test_delay_line_bad_commands() -> None:
    """Out-of-order stamps and wrong shapes raise ValueError."""
    robot = DelayLineRobot(TAU, np.zeros(2))
    robot.command(1.0, [0.0, 0.0])
    with pytest.raises(ValueError):
        robot.command(1.0, [0.0, 0.0])
    with pytest.raises(ValueError):
        robot.command(2.0, [0.0])
    with pytest.raises(ValueError):
        robot.command(2.0, [0.0, 0.0], [np.inf, 0.0])


# --- DynamicRobot --------------------------------------------------------------------------

def _track(robot: DynamicRobot, v_des: np.ndarray, duration: float) -> tuple[np.ndarray, ...]:
    for _ in range(int(round(duration / 0.01))):
        q, v = robot.step(v_des, 0.01)
    return q, v


def test_p_loop_tracks_velocity_with_gravity_compensation() -> None:
    """With G(q) compensated the P loop tracks q̇_d closely; without, it sags by K⁻¹G(q).

    Measured with K = 100 N m s/rad, q̇_d = 0.2 rad/s, after 1 s: tracking error ≤ 0.008 rad/s
    compensated (Coriolis and changing inertia only); 0.375 rad/s sag uncompensated.
    """
    arm = _SampleArm()
    v_des = np.full(6, 0.2)
    _, v = _track(DynamicRobot(arm, Q0, k_vel=100.0), v_des, 1.0)
    assert np.max(np.abs(v - v_des)) < 0.02
    q, v = _track(DynamicRobot(arm, Q0, k_vel=100.0, gravity_compensation=False), v_des, 1.0)
    sag = v - v_des
    assert np.max(np.abs(sag)) > 0.2
    np.testing.assert_allclose(sag, -arm.gravity(q) / 100.0, atol=0.05)


def test_robot_at_rest_stays_put_with_gravity_compensation() -> None:
    """v0 = q̇_d = 0 and G compensated: no drift; uncompensated, the arm falls."""
    arm = _SampleArm()
    q, v = _track(DynamicRobot(arm, Q0), np.zeros(6), 0.5)
    np.testing.assert_allclose(q, Q0, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    q, _ = _track(DynamicRobot(arm, Q0, gravity_compensation=False), np.zeros(6), 0.5)
    assert np.max(np.abs(q - Q0)) > 0.05


def test_kinetic_energy_decreases_monotonically_at_zero_reference() -> None:
    """With q̇_d = 0 and G compensated, d/dt ½q̇ᵀDq̇ = −q̇ᵀK q̇ ≤ 0: energy only dissipates."""
    robot = DynamicRobot(_SampleArm(), Q0, v0=np.ones(6), k_vel=100.0)
    energy = [robot.kinetic_energy()]
    for _ in range(200):
        robot.step(np.zeros(6), 0.01)
        energy.append(robot.kinetic_energy())
    energy = np.array(energy)
    assert energy[0] > 10.0
    assert np.all(np.diff(energy) <= 1e-12 * energy[0])
    assert energy[-1] < 1e-6 * energy[0]


def test_large_gains_at_small_substeps_stay_finite() -> None:
    """K = 1e4 at 20 µs sub-steps: no NaN, and the loop tracks tightly."""
    robot = DynamicRobot(_SampleArm(), Q0, k_vel=1e4, substep_s=2e-5)
    v_des = np.full(6, 0.3)
    for _ in range(5):
        q, v = robot.step(v_des, 0.01)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
    assert np.max(np.abs(v - v_des)) < 0.01


def test_unstable_substep_is_refused() -> None:
    """A gain the explicit integrator cannot follow at the sub-step raises ConfigError."""
    with pytest.raises(ConfigError, match='substep_s'):
        DynamicRobot(_SampleArm(), Q0, k_vel=1e4, substep_s=1e-3)


def test_gain_forms_agree() -> None:
    """k_vel as scalar, (n,) and (n, n) give the same motion."""
    arm = _SampleArm()
    v_des = np.linspace(-0.3, 0.3, 6)
    results = [_track(DynamicRobot(arm, Q0, k_vel=k), v_des, 0.1)
               for k in (50.0, np.full(6, 50.0), 50.0 * np.eye(6))]
    for q, v in results[1:]:
        np.testing.assert_allclose(q, results[0][0], atol=1e-12)
        np.testing.assert_allclose(v, results[0][1], atol=1e-12)


@pytest.mark.parametrize('kwargs, name', [
    ({'k_vel': -1.0}, 'k_vel'), ({'k_vel': np.ones(5)}, 'k_vel'),
    ({'k_vel': np.diag([1.0, 1, 1, 1, 1, -1])}, 'k_vel'), ({'substep_s': 0.0}, 'substep_s'),
    ({'q0': np.zeros(5)}, 'q0'), ({'v0': np.full(6, np.nan)}, 'v0'),
])
def test_dynamic_robot_bad_arguments(kwargs: dict, name: str) -> None:
    """Bad gains, sub-steps and initial states raise ConfigError naming the argument."""
    args = {'q0': Q0, **kwargs}
    with pytest.raises(ConfigError, match=name):
        DynamicRobot(_SampleArm(), **args)


def test_step_rejects_bad_reference() -> None:
    """A wrong-shaped reference or a non-positive duration raises ValueError."""
    robot = DynamicRobot(_SampleArm(), Q0)
    with pytest.raises(ValueError):
        robot.step(np.zeros(5), 0.01)
    with pytest.raises(ValueError):
        robot.step(np.zeros(6), 0.0)


def test_with_the_bundled_puma_model() -> None:
    """The package's RobotModel (PUMA 560 with armature) drives the dynamic robot."""
    robot_model = pytest.importorskip('cbf_safety.core.robot_model')
    puma = robot_model.RobotModel.bundled('puma560')
    q0 = np.array([0.0, 0.3, -0.5, 0.0, 0.4, 0.0])
    v_des = np.full(6, 0.1)
    _, v = _track(DynamicRobot(puma, q0, k_vel=100.0), v_des, 1.0)
    assert np.max(np.abs(v - v_des)) < 0.01
