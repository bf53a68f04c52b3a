"""One round of the co-design NLP: the fixed design reproduces the NLP strategy, the
envelope derivatives match finite differences, a free round improves within its limits."""

import numpy as np
import pytest

from psfhv_opt import kinematics
from psfhv_opt.codesign.constraints import SteadyPoint
from psfhv_opt.codesign.launch import LaunchConstraint, LaunchLinear, launch_time
from psfhv_opt.codesign.problem import CodesignProblem, RoundSettings
from psfhv_opt.codesign.space import DESIGN_FIELDS, DesignSpace
from psfhv_opt.strategies import nlp, run_strategy


@pytest.fixture(scope="module")
def space(params, bounds):
    return DesignSpace(
        params,
        DESIGN_FIELDS,
        [bounds[f][0] for f in DESIGN_FIELDS],
        [bounds[f][1] for f in DESIGN_FIELDS],
    )


@pytest.fixture(scope="module")
def schedules(params, short_terms):
    return {t.name: run_strategy("dp", params, t.cycle, 0.6, soc_grid=201) for t in short_terms}


@pytest.fixture(scope="module")
def models():
    return {}


def _fixed(space, terms, schedules, theta, models):
    settings = RoundSettings(trust_region=None, fix_design=True)
    return CodesignProblem(space, terms, schedules, theta, settings, models).solve()


def test_fixed_design_is_the_nlp_strategy(params, space, short_terms, schedules, models):
    term = short_terms[0]
    fixed = _fixed(space, [term], schedules, space.reference, models)
    plain = nlp.solve(params, term.cycle, 0.6, schedule=schedules[term.name])
    assert fixed.status == "ok" and plain.ok
    # The same transcription with the design as held variables: the same optimum.
    assert fixed.results[term.name].summary["fuel_g"] == pytest.approx(
        plain.summary["fuel_g"], rel=1e-6
    )
    # The objective is the re-simulated fuel [L/100 km] (Euler = simulate's step).
    assert fixed.objective_l_per_100km == pytest.approx(fixed.combined_l_per_100km, rel=1e-9)


@pytest.mark.parametrize("name", ["k1", "k_fd"])
def test_envelope_derivative_matches_central_differences(
    space, short_terms, schedules, models, name
):
    term = short_terms[0]
    base = _fixed(space, [term], schedules, space.reference, models)
    i = space.fields.index(name)
    h = 1e-3 * space.reference[i]
    step = np.zeros(space.size)
    step[i] = h
    plus = _fixed(space, [term], schedules, space.reference + step, models)
    minus = _fixed(space, [term], schedules, space.reference - step, models)
    fd = (plus.objective_l_per_100km - minus.objective_l_per_100km) / (2 * h)
    assert base.gradient_l_per_100km[i] == pytest.approx(fd, rel=0.02)
    assert abs(fd) > 0


@pytest.fixture(scope="module")
def launch_at_paper(params):
    return launch_time(params, LaunchConstraint(intervals_per_s=4.0), DESIGN_FIELDS)


def test_free_round_improves_within_its_trust_region_and_constraints(
    params, space, short_terms, schedules, models, launch_at_paper
):
    # The launch row linearised at the start, with a reference 0.05 s faster than the start
    # design: the row must pull the design to a faster launch.
    at = launch_at_paper
    reference = at["t_s"] - 0.05
    linear = LaunchLinear(at["t_s"], at["gradient_s"], space.reference, reference)
    settings = RoundSettings(
        trust_region=0.05,
        steady_points=(
            SteadyPoint("top_speed", 200.0, 0.0),
            SteadyPoint("gradeability", 15.0, 40.0),
        ),
        launch=linear,
    )
    free = CodesignProblem(space, short_terms, schedules, space.reference, settings, models).solve()
    fixed = _fixed(space, short_terms, schedules, space.reference, models)
    assert free.status == "ok", free.message
    assert free.combined_l_per_100km < fixed.combined_l_per_100km
    step = np.abs(free.theta / space.reference - 1.0)
    assert np.all(step <= 0.05 + 1e-7)
    assert space.contains(free.theta, rtol=1e-7)
    assert kinematics.design_feasibility(space.params(free.theta).design)[0]
    assert min(free.steady_margins.values()) >= -1e-7
    assert free.launch["t_0_100_linear_s"] <= reference + 1e-6
    # The OCP at the new design passes; the linearisation's error over a 5 % step is
    # below 0.1 s (0.07 s here; the outer loop rejects a round whose OCP check fails).
    check = launch_time(
        space.params(free.theta), LaunchConstraint(intervals_per_s=4.0), DESIGN_FIELDS
    )
    assert check["t_s"] <= reference
    assert check["t_s"] == pytest.approx(free.launch["t_0_100_linear_s"], abs=0.1)
    for result in free.results.values():  # the schedule is kept and replays at the new design
        assert result.ok


def test_launch_as_a_phase_of_the_nlp(params, space, short_terms, schedules, models):
    # launch_mode = "phase": the launch's states and controls are variables of the round's
    # NLP; its time row binds the design like the linearised row does.
    spec = LaunchConstraint(intervals_per_s=4.0)
    reference = launch_time(params, spec)["t_s"] - 0.05
    settings = RoundSettings(
        trust_region=0.05, launch=LaunchConstraint(intervals_per_s=4.0, time_max_s=reference)
    )
    free = CodesignProblem(
        space, short_terms[:1], schedules, space.reference, settings, models
    ).solve()
    assert free.status == "ok", free.message
    assert free.launch["t_0_100_s"] <= reference + 1e-6
    # The launch the NLP found is one the OCP at that design confirms (it can only be
    # faster: the co-design does not minimise the launch time).
    check = launch_time(space.params(free.theta), spec)["t_s"]
    assert check <= free.launch["t_0_100_s"] + 1e-3
