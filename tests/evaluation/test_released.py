"""Fidelity checks of the paper's yardstick (issue 22): the paper authors' released Mod-EMLP pair, flown
here on ``figure8`` under their own convention, reproduces the numbers its authors measured in their
own simulator; the geometric controller flies the same curve almost exactly; and the learning-curve
benchmark scores controllers as the trainer scores policies."""
from __future__ import annotations

import pytest

from equirotor.control import get_controller
from equirotor.dynamics import QuadParams
from equirotor.evaluation import flight_metrics, fly
from equirotor.evaluation.released import AUTHORS_NUMBERS, RELEASED_ACTORS, controller_benchmark, released_controllers, released_dir

FOUND = released_dir()
needs_released = pytest.mark.skipif(FOUND is None, reason="the paper authors' released actors are not found "
                                     "(shared/reference-policies/gym-rotor beside the checkout, or $EQUIROTOR_RELEASED)")


@pytest.fixture(scope="module")
def mod_pair_flight():
    ctrl = released_controllers()["released Mod-EMLP pair"]
    return fly(ctrl, "figure8")


@needs_released
def test_released_mod_pair_reproduces_its_authors_numbers(mod_pair_flight):
    log = mod_pair_flight
    assert not log.crashed.any()
    assert log.meta["duration"] == pytest.approx(27.0)
    m = flight_metrics(log)
    want = AUTHORS_NUMBERS["released Mod-EMLP pair"]
    for key in ("ex_axis_rmse_cm", "ev_axis_rmse_cms", "eW_axis_rmse_degs", "f_rms_N"):
        assert m[key] == pytest.approx(want[key], rel=0.03), key
    assert abs(m["eb1_rmse_deg"] - want["eb1_rmse_deg"]) <= 0.05
    # the same flight in the norm convention is about twice as large: the two are different quantities
    assert m["ex_rmse_cm"] > 2.0 * m["ex_axis_rmse_cm"]


@needs_released
def test_released_folder_and_errors(tmp_path, monkeypatch):
    assert set(released_controllers()) == set(RELEASED_ACTORS)
    with pytest.raises(ValueError, match="lacks.*MODUL_agent0.pt"):
        released_dir(tmp_path)
    monkeypatch.setenv("EQUIROTOR_RELEASED", str(tmp_path))
    assert released_dir() is None and released_controllers() == {}


def test_geometric_controller_flies_the_figure_eight_under_two_millimetres():
    m = flight_metrics(fly("geometric", "figure8"))
    assert m["ex_axis_rmse_cm"] < 0.2 and m["ex_rmse_cm"] < 0.2


def test_controller_benchmark_scores_the_geometric_controller_as_documented():
    """definitions §8: the geometric controller scores 0.88 on the learning-curve benchmark."""
    res = controller_benchmark(get_controller("geometric", QuadParams()))
    assert res.benchmark == pytest.approx(0.88, abs=0.01)
    assert res.crashed.sum() == 1 and res.steps == 1000  # one evaluation start is beyond its gains
    # a controller that commands nothing falls out of the envelope and scores far less
    class Off:
        name = "off"

        def __call__(self, state, ref, dt):
            import numpy as np

            return np.zeros(state.n), np.zeros((state.n, 3))

    off = controller_benchmark(Off())
    assert off.crashed.all() and off.benchmark < 0.5
