"""Figures of traced families: the files, the axis labels and units, the plotted data.

Expected values come from outside the plotting code: the system's coordinates and SI
units, the linearisation of the double pendulum written out by hand, and the
reflection symmetry q1 = -q0 of its Rosenberg modes.
"""

import re

import casadi as cs
import matplotlib

matplotlib.use("Agg")
import matplotlib.image
import matplotlib.pyplot as plt
import numpy as np
import pytest
import scipy.linalg

import lsm_ocp
from lsm_ocp.viz.plot import family_figure, plot_backbone, plot_generator

ENERGY_MAX = 1.0  # J


def trace(system, mode, energy_max=ENERGY_MAX):
    return lsm_ocp.trace_family(system, mode=mode, energy_max=energy_max, progress=False)


@pytest.fixture(scope="module")
def family():
    """double-pendulum-s1, family 1 to 1 J (a fraction of a second)."""
    return trace(lsm_ocp.library.get("double-pendulum-s1"), 1)


@pytest.fixture(scope="module")
def second_family():
    return trace(lsm_ocp.library.get("double-pendulum-s1"), 2)


@pytest.fixture
def axes():
    figure, ax = plt.subplots()
    yield ax
    plt.close(figure)


def name_and_unit(label):
    """('q1', 'rad') from '$q_1$ (rad)': the text before the parenthesis with TeX markup
    removed, and the unit in the final parenthesis (None if there is none)."""
    found = re.fullmatch(r"(.*?)\s*\(([^()]*)\)", label.strip())
    text, unit = (found.group(1), found.group(2)) if found else (label, None)
    for markup in ("\\mathrm", "\\text", "$", "_", "{", "}", "\\"):
        text = text.replace(markup, "")
    return text.strip(), unit


def linear_frequency():
    """f = omega_1 / (2 pi) of double-pendulum-s1 (Hz) from its linearisation at q = 0,
    written out from the model: M(0) = [[I + 5 m d^2, 2 m d^2], [2 m d^2, I + m d^2]]
    and V = k/2 q2^2 - m g d (2 cos q1 + cos(q1 + q2)), so that
    K = [[3 m g d, m g d], [m g d, k + m g d]]."""
    inertia, mass, length, gravity, stiffness = 1 / 12, 0.4, 1.0, 9.81, 10.0
    md2, mgd = mass * length**2, mass * gravity * length
    M = np.array([[inertia + 5 * md2, 2 * md2], [2 * md2, inertia + md2]])
    K = np.array([[3 * mgd, mgd], [mgd, stiffness + mgd]])
    return np.sqrt(scipy.linalg.eigh(K, M, eigvals_only=True)[0]) / (2 * np.pi)


# -- files ------------------------------------------------------------------------------


@pytest.mark.parametrize(("suffix", "magic"), [("png", b"\x89PNG\r\n\x1a\n"), ("pdf", b"%PDF-")])
def test_family_figure_writes_the_file(family, tmp_path, suffix, magic):
    path = tmp_path / f"family.{suffix}"
    figure = family_figure(family, path)
    assert path.stat().st_size > 5000
    assert path.read_bytes()[: len(magic)] == magic
    assert not plt.fignum_exists(figure.number)  # closed once saved
    if suffix == "png":
        image = matplotlib.image.imread(path)
        assert image.ndim == 3 and image.shape[2] in (3, 4)
        assert np.std(image[..., :3]) > 0.01  # something is drawn


def test_family_figure_labels_and_title(family):
    figure = family_figure(family)
    try:
        left, right = figure.axes
        assert name_and_unit(left.get_xlabel()) == ("q1", "rad")
        assert name_and_unit(left.get_ylabel()) == ("q2", "rad")
        assert "double-pendulum-s1" in left.get_title()
        assert name_and_unit(right.get_xlabel())[1] == "J"
        assert name_and_unit(right.get_ylabel())[1] == "Hz"
        assert right.get_xscale() == "log"
    finally:
        plt.close(figure)


def test_family_figure_of_two_families_in_the_paper_colours(family, second_family):
    figure = family_figure([family, second_family])
    try:
        left, right = figure.axes
        legend = [text.get_text() for text in left.get_legend().get_texts()]
        assert any("family 1" in text for text in legend)
        assert any("family 2" in text for text in legend)
        colours = [matplotlib.colors.to_hex(line.get_color()) for line in right.get_lines()]
        # the q0-side colour of each family: tab:blue for family 1, tab:purple for family 2
        assert matplotlib.colors.to_hex("tab:blue") in colours
        assert matplotlib.colors.to_hex("tab:purple") in colours
    finally:
        plt.close(figure)


# -- the generator ----------------------------------------------------------------------


def test_plot_generator_labels_name_the_coordinates(family, axes):
    assert plot_generator(family, axes) is axes
    assert name_and_unit(axes.get_xlabel()) == ("q1", "rad")
    assert name_and_unit(axes.get_ylabel()) == ("q2", "rad")


def test_plot_generator_with_the_coordinates_swapped(family, axes):
    plot_generator(family, axes, coordinates=(1, 0))
    assert name_and_unit(axes.get_xlabel()) == ("q2", "rad")
    assert name_and_unit(axes.get_ylabel()) == ("q1", "rad")
    first = axes.get_lines()[0]
    np.testing.assert_array_equal(first.get_xdata()[1:], family.brake_points[:, 0, 1])


def test_plot_generator_draws_both_branches_from_the_equilibrium(family, axes):
    """qbar = 0 for double-pendulum-s1 (hanging down, spring at rest), and its modes are
    Rosenberg modes: the q1 branch is the q0 branch reflected through qbar."""
    plot_generator(family, axes)
    first, second, marker = axes.get_lines()[:3]
    np.testing.assert_allclose(marker.get_xydata(), [[0.0, 0.0]], atol=1e-12)
    q0_side, q1_side = first.get_xydata(), second.get_xydata()
    assert q0_side.shape == (len(family) + 1, 2)
    np.testing.assert_allclose(q0_side[0], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(q0_side[1:], family.brake_points[:, 0], rtol=0, atol=0)
    np.testing.assert_allclose(q1_side, -q0_side, atol=1e-8)
    assert np.linalg.norm(q0_side[-1]) > 0.1  # the branch has left the equilibrium


# -- the backbone -----------------------------------------------------------------------


def test_plot_backbone_axes_and_the_linear_frequency(family, axes):
    assert plot_backbone(family, axes) is axes
    assert axes.get_xscale() == "log"
    text, unit = name_and_unit(axes.get_xlabel())
    assert unit == "J" and "E" in text
    text, unit = name_and_unit(axes.get_ylabel())
    assert unit == "Hz" and "1/T" in text
    curve, linear = axes.get_lines()[:2]
    # the dotted line: the linear frequency of the hand-derived linearisation
    np.testing.assert_allclose(linear.get_ydata(), linear_frequency(), rtol=1e-9)
    energies, frequencies = curve.get_xdata(), curve.get_ydata()
    assert energies[-1] == ENERGY_MAX
    np.testing.assert_allclose(frequencies, 1 / family.periods, rtol=1e-15)
    # the backbone starts at the linear limit
    assert energies[0] < 0.1 * ENERGY_MAX
    assert frequencies[0] == pytest.approx(linear_frequency(), rel=1e-2)


# -- labels that fit the model -------------------------------------------------------------


def test_coupled_mass_coordinates_are_labelled_in_metres(axes):
    family = trace(lsm_ocp.library.get("coupled-masses-s1"), 1, energy_max=0.5)
    plot_generator(family, axes)
    assert name_and_unit(axes.get_xlabel()) == ("q1", "m")
    assert name_and_unit(axes.get_ylabel()) == ("q2", "m")


def test_named_coordinates_appear_in_the_labels(axes):
    q = cs.SX.sym("q", 2)
    V = 0.5 * q[0] ** 2 + 1.5 * q[1] ** 2 + 0.1 * q[0] ** 4 + 0.3 * q[0] ** 2 * q[1] ** 2
    system = lsm_ocp.MechanicalSystem(
        q, cs.SX.eye(2), V, name="named", periodic=True, coordinates=("shoulder", "elbow")
    )
    family = trace(system, 1, energy_max=0.5)
    plot_generator(family, axes)
    assert name_and_unit(axes.get_xlabel()) == ("shoulder", "rad")
    assert name_and_unit(axes.get_ylabel()) == ("elbow", "rad")


def test_two_families_list_each_legend_entry_once(family, second_family):
    """Both families end at ENERGY_MAX: their oscillations, the equilibrium and the
    dotted linear frequencies must still be listed once each."""
    figure = family_figure([family, second_family])
    try:
        left, right = figure.axes
        left_texts = [text.get_text() for text in left.get_legend().get_texts()]
        right_texts = [text.get_text() for text in right.get_legend().get_texts()]
        assert len(left_texts) == len(set(left_texts))
        assert len(right_texts) == len(set(right_texts))
        # q0 and q1 side of two families, qbar, one oscillation per family
        assert len(left_texts) == 2 * 2 + 1 + 2
        assert sum("mode at 1 J" in text for text in left_texts) == 2
        assert sorted(t for t in right_texts if t.startswith("family")) == [
            "family 1",
            "family 2",
        ]
    finally:
        plt.close(figure)


def test_the_dotted_linear_frequency_is_in_the_legend(family, axes):
    plot_backbone(family, axes)
    handles, texts = axes.get_legend_handles_labels()
    linear = [h for h, t in zip(handles, texts, strict=True) if "linear" in t]
    assert len(linear) == 1
    assert linear[0].get_linestyle() == ":"
    np.testing.assert_allclose(linear[0].get_ydata(), linear_frequency(), rtol=1e-9)


def test_tick_labels_carry_no_offset(axes):
    """A stiff spring makes the backbone almost flat: frequencies that agree to 4 digits
    would get an offset ('+4.5e-1') from matplotlib's default formatter."""
    q = cs.SX.sym("q", 1)
    k = 80.0
    system = lsm_ocp.MechanicalSystem(q, cs.SX(1.0), 0.5 * k * q[0] ** 2 + 0.01 * q[0] ** 4)
    family = trace(system, 1, energy_max=0.05)
    frequencies = 1 / family.periods
    assert np.ptp(frequencies) < 1e-3 * frequencies.mean()  # a narrow range indeed
    plot_backbone(family, axes)
    axes.figure.canvas.draw()
    assert axes.yaxis.get_offset_text().get_text() == ""
    assert axes.yaxis.get_major_formatter().get_useOffset() is False
    # the ticks read as the frequencies themselves (np.sqrt(k) / (2 pi) = 1.4235 Hz)
    texts = [t.get_text().replace("\u2212", "-") for t in axes.get_yticklabels()]
    ticks = [float(text) for text in texts if text]
    assert min(ticks) > 1.0 and max(ticks) < 2.0
    assert np.sqrt(k) / (2 * np.pi) == pytest.approx(frequencies[0], rel=1e-3)
