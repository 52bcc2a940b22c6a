"""lsm_ocp.regulate: the regulated plant against physics computed here (the double
pendulum's equations written out, quadratures of the returned samples)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

import lsm_ocp
from lsm_ocp.errors import FileError, ModelError

# the paper's double pendulum (M_DP, V_s1): m = 0.4 kg, I = 1/12 kg m^2, d = 1 m, g = 9.81
m, I, d, g = 0.4, 1 / 12, 1.0, 9.81


def inertia(q):
    c = math.cos(q[1])
    return np.array(
        [[I + m * d**2 * (3 + 2 * c), m * d**2 * (1 + c)], [m * d**2 * (1 + c), I + m * d**2]]
    )


def bias(q, qdot, k):
    """C(q, qdot) qdot + grad V(q) of V = k/2 q2^2 - d m g (2 cos q1 + cos(q1 + q2))."""
    s = m * d**2 * math.sin(q[1])
    coriolis = np.array([-2 * s * qdot[0] * qdot[1] - s * qdot[1] ** 2, s * qdot[0] ** 2])
    gravity = (
        d * m * g * np.array([2 * math.sin(q[0]) + math.sin(q[0] + q[1]), math.sin(q[0] + q[1])])
    )
    return coriolis + gravity + np.array([0.0, k * q[1]])


@pytest.fixture(scope="module")
def system(systems):
    return systems("double-pendulum-s1")


@pytest.fixture(scope="module")
def mode(system):
    return lsm_ocp.solve_mode(system, 1, 2.0)


@pytest.fixture(scope="module")
def damped(system, mode):
    """D = 0.05 N m s/rad, from rest at half the brake point, 10 periods."""
    return lsm_ocp.regulate(system, mode, 0.05, start=(0.5 * mode.q0, np.zeros(2)), periods=10)


def last_periods(regulation, count=5):
    return regulation.t >= regulation.t[-1] - count * regulation.period - 1e-9


def test_no_damping_exact_model_on_the_orbit_needs_no_torque(system, mode):
    regulation = lsm_ocp.regulate(system, mode, 0.0, periods=10)
    q, _ = mode.sample(np.linspace(0, mode.period, 400))
    largest = max(np.max(np.abs(bias(qk, np.zeros(2), 10.0))) for qk in q)
    assert largest > 1.0  # N m: gravity and spring along the orbit
    assert np.max(np.abs(regulation.torque)) < 1e-8 * largest
    assert np.max(regulation.distance) < 1e-7
    assert regulation.t[-1] == pytest.approx(10 * mode.period)


def test_damped_steady_state_power_balance_and_torque(damped):
    r = damped
    s = last_periods(r)
    t, u, qdot = r.t[s], r.torque[s], r.qdot[s]
    power_in = np.trapezoid(np.sum(u * qdot, axis=1), t) / (t[-1] - t[0])
    dissipated = np.trapezoid(0.05 * np.sum(qdot**2, axis=1), t) / (t[-1] - t[0])
    assert dissipated > 0.01
    assert abs(power_in - dissipated) < 1e-4 * dissipated
    assert r.power_in == pytest.approx(power_in, rel=1e-12)
    assert r.dissipated == pytest.approx(dissipated, rel=1e-12)
    # the torque is D qdot once the attraction term has decayed
    residual = np.max(np.abs(r.torque - 0.05 * r.qdot), axis=1)
    first = r.t <= r.period
    assert np.max(residual[first]) > 0.1  # the transient from half the amplitude
    assert np.max(residual[s]) < 1e-6 * np.max(np.abs(0.05 * r.qdot[s]))


def test_from_rest_settles_within_five_periods(damped, mode):
    assert damped.settling_time < 5 * mode.period
    assert np.all(damped.distance[damped.t >= 5 * mode.period] < 1e-6)
    assert abs(damped.measured_period - mode.period) < 1e-6 * mode.period
    assert abs(damped.period_error) < 1e-6
    assert damped.energy[-1] == pytest.approx(2.0, abs=1e-6)


def test_swing_up_from_near_the_equilibrium(system, mode):
    regulation = lsm_ocp.regulate(
        system, mode, 0.01, start=(0.01 * mode.q0, np.zeros(2)), periods=6
    )
    assert regulation.settling_time < 5 * mode.period
    assert regulation.distance[-1] < 1e-6


def test_exact_rest_at_the_equilibrium_is_refused_by_the_orbit_controller(system, mode):
    with pytest.raises(ValueError, match=r"exact rest at the equilibrium.*tracking"):
        lsm_ocp.regulate(system, mode, 0.01, start=(np.zeros(2), np.zeros(2)))
    # the time-indexed controller starts from there
    tracking = lsm_ocp.regulate(
        system, mode, 0.01, controller="tracking", start=(np.zeros(2), np.zeros(2)), periods=8
    )
    assert tracking.distance[-1] < 1e-6


def test_the_trajectory_is_the_plants(system, mode):
    """Re-integrated here with the returned torque samples as input: the same q."""
    plant = system.with_params(stiffness=10.5)
    regulation = lsm_ocp.regulate(
        system, mode, 0.05, plant=plant, start=(0.9 * mode.q0, np.zeros(2)), periods=1
    )
    torque = CubicSpline(regulation.t, regulation.torque)

    def rhs(t, x):
        q, qdot = x[:2], x[2:]
        qddot = np.linalg.solve(inertia(q), torque(t) - 0.05 * qdot - bias(q, qdot, 10.5))
        return np.r_[qdot, qddot]

    x0 = np.r_[regulation.q[0], regulation.qdot[0]]
    again = solve_ivp(
        rhs, (0, mode.period), x0, "DOP853", t_eval=regulation.t, rtol=1e-12, atol=1e-12
    )
    assert np.max(np.abs(regulation.torque)) > 0.1  # a real transient
    assert np.max(np.abs(again.y[:2].T - regulation.q)) < 1e-6


def test_harmonic_reference_costs_the_predicted_torque(system, mode):
    D = 0.05
    natural = lsm_ocp.regulate(system, mode, D, periods=8)
    harmonic = lsm_ocp.regulate(
        system, mode, D, controller="tracking", reference="harmonic", periods=8
    )
    # along the harmonic reference u = M qddot + c + grad V + D qdot
    t = np.linspace(0, mode.period, 2001)
    w, centre, amplitude = 2 * np.pi / mode.period, (mode.q0 + mode.q1) / 2, (mode.q0 - mode.q1) / 2
    q = centre + amplitude * np.cos(w * t)[:, None]
    qdot = -amplitude * w * np.sin(w * t)[:, None]
    qddot = -amplitude * w**2 * np.cos(w * t)[:, None]
    u = np.array(
        [inertia(a) @ c + bias(a, b, 10.0) + D * b for a, b, c in zip(q, qdot, qddot, strict=True)]
    )
    harmonic_rms = np.sqrt(np.trapezoid(np.sum(u**2, axis=1), t) / mode.period)
    # along the natural orbit only the damping is replaced: u = D qdot
    _, velocity, _ = mode.sample(t, velocities=True)
    natural_rms = np.sqrt(np.trapezoid(np.sum((D * velocity) ** 2, axis=1), t) / mode.period)
    predicted = harmonic_rms / natural_rms
    assert predicted > 1.2
    assert natural.torque_rms_total == pytest.approx(natural_rms, rel=1e-6)
    assert harmonic.torque_rms_total == pytest.approx(harmonic_rms, rel=1e-6)
    assert harmonic.torque_rms_total / natural.torque_rms_total == pytest.approx(
        predicted, rel=1e-6
    )
    # and the injected energy still only replaces the damping loss at steady state
    assert harmonic.power_in == pytest.approx(harmonic.dissipated, rel=1e-4)


def test_torque_limit_is_reported(system, mode):
    regulation = lsm_ocp.regulate(
        system, mode, 0.05, start=(0.5 * mode.q0, np.zeros(2)), torque_limit=0.5, periods=3
    )
    assert np.max(np.abs(regulation.torque)) <= 0.5 + 1e-12
    assert regulation.saturation_events
    assert np.all(regulation.saturated > 0)
    assert "torque limit" in regulation.summary()


def test_family_target(system, mode):
    family = lsm_ocp.trace_family(system, 1, 2.5, max_step=0.5, progress=False)
    regulation = lsm_ocp.regulate(system, (family, 2.0), 0.01, periods=2)
    assert regulation.mode.period == pytest.approx(mode.period, rel=1e-7)


def test_save_load_and_export(tmp_path, system, damped):
    path = damped.save(tmp_path / "reg.json")
    back = lsm_ocp.Regulation.load(path)
    assert np.array_equal(back.q, damped.q) and np.array_equal(back.torque, damped.torque)
    assert back.power_in == damped.power_in and back.system.differences(system) == []
    assert back.summary() == damped.summary()
    with pytest.raises(FileError, match="not that model"):
        lsm_ocp.Regulation.load(path, system.with_params(stiffness=11.0))
    with pytest.raises(FileError, match="exists"):
        damped.save(path)
    csv_path = damped.export(tmp_path / "reg.csv")
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header == [
        "t", "q_q1", "q_q2", "qdot_q1", "qdot_q2", "p_q1", "p_q2", "energy", "u_q1", "u_q2"
    ]  # fmt: skip
    table = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    assert np.array_equal(table[:, 8:], damped.torque)
    data = np.load(damped.export(tmp_path / "reg.npz"))
    assert np.array_equal(data["u"], damped.torque)
    assert np.allclose(data["p"][0], inertia(damped.q[0]) @ damped.qdot[0], atol=1e-14)


@pytest.mark.parametrize(
    ("changes", "error", "match"),
    [
        ({"damping": [[0.1, 0.0], [0.0, -0.1]]}, ValueError, "positive semidefinite"),
        ({"damping": [[0.1, 0.05], [0.0, 0.1]]}, ValueError, "symmetric"),
        ({"gains": {"stiffness": float("nan")}}, ValueError, "finite"),
        ({"gains": {"stifness": 1.0}}, ValueError, "unknown key"),
        ({"reference": "harmonic"}, ValueError, "controller='tracking'"),
        ({"controller": "pid"}, ValueError, "controller must be one of"),
        ({"torque_limit": -1.0}, ValueError, "torque_limit"),
        ({"periods": 0}, ValueError, "periods"),
        ({"periods": 1001}, ValueError, "periods must be an integer from 1 to 1000"),
    ],
)
def test_bad_options(system, mode, changes, error, match):
    arguments = {"damping": 0.05, **changes}
    with pytest.raises(error, match=match):
        lsm_ocp.regulate(system, mode, **arguments)


def test_target_of_another_model(system, mode):
    with pytest.raises(ModelError, match="not of the model given"):
        lsm_ocp.regulate(system.with_params(stiffness=12.0), mode, 0.05)


def test_plant_with_other_coordinates(system, mode):
    with pytest.raises(ModelError, match="coordinates"):
        lsm_ocp.regulate(system, mode, 0.05, plant=lsm_ocp.library.get("pendulum-5"))


def test_plot_regulation(tmp_path, system, mode, damped):
    from lsm_ocp.plot import plot_regulation

    harmonic = lsm_ocp.regulate(
        system, mode, 0.05, controller="tracking", reference="harmonic", periods=2
    )
    path = tmp_path / "reg.png"
    figure = plot_regulation([damped, harmonic], path)
    assert path.stat().st_size > 10_000
    assert len(figure.axes) == 4


def test_cli_regulate(tmp_path, capsys):
    from lsm_ocp.cli import main

    out, saved = tmp_path / "reg.npz", tmp_path / "reg.json"
    code = main(
        [
            "regulate", "double-pendulum-s1", "--energy", "2", "--damping", "0.05",
            "--controller", "tracking", "--plant-param", "stiffness=10.5", "--periods", "3",
            "--out", str(out), "--save", str(saved),
        ]
    )  # fmt: skip
    assert code == 0
    text, err = capsys.readouterr()
    assert "tracking controller" in text and "stiffness = 10.5" in text and "power in" in text
    # progress on stderr only: what is simulated, then the periods reached
    assert "regulate: simulating 3 periods of double-pendulum-s1 mode 1" in err
    assert "regulate: period 1/3" in err and "regulate: period 3/3" in err
    assert "regulate:" not in text
    assert np.load(out)["u"].shape == (601, 2)
    back = lsm_ocp.Regulation.load(saved)
    assert back.plant.params["stiffness"] == 10.5
    assert main(["regulate", "double-pendulum-s1", "--damping=-0.05,0.1", "--periods", "1"]) == 2
    assert "error: --damping must be positive semidefinite" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ("--damping 0.1 --periods 100000 --samples-per-period 8", "argument --periods: 100000"),
        ("--damping 0.1,0.2,0.3", "error: --damping must be a number, 2 numbers"),
        ("--damping 0.1 --torque-limit=-1", "error: --torque-limit must be a positive number"),
    ],
)
def test_cli_regulate_refuses_before_any_work_naming_the_flag(capsys, argv, message):
    """Refused before the target is solved (no progress line), in the flags' names."""
    from lsm_ocp.cli import main

    assert main(["regulate", "double-pendulum-s1", *argv.split()]) == 2
    err = capsys.readouterr().err
    assert message in err and "regulate: simulating" not in err
    assert "double-pendulum-s1 mode 1 [" not in err  # no trace to the target either


def test_regulate_progress_false_prints_nothing(system, mode, capsys):
    lsm_ocp.regulate(system, mode, 0.05, periods=1, progress=False)
    assert capsys.readouterr().err == ""
