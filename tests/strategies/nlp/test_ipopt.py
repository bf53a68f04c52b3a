"""The polish of an acceptable-level stop (``ipopt.polish_run``) on a small NLP."""

import casadi as ca
import numpy as np

from psfhv_opt.strategies.nlp import ipopt


class _Rosenbrock:
    """min (1 - x)^2 + 100 (y - x^2)^2 s.t. x + y >= -5: the duck type ``run_ipopt`` takes."""

    n_x, n_g = 2, 1

    def solver(self, options, verbose, expand):
        z = ca.SX.sym("z", 2)
        f = (1 - z[0]) ** 2 + 100 * (z[1] - z[0] ** 2) ** 2
        opts = {"ipopt.print_level": 0, "print_time": False}
        opts.update({f"ipopt.{k}": v for k, v in options.items()})
        return ca.nlpsol(
            "s", "ipopt", {"x": z, "f": f, "g": z[0] + z[1], "p": ca.SX.sym("p", 0)}, opts
        )


BOUNDS = ([], [-10.0, -10.0], [10.0, 10.0], [-5.0], [np.inf])


def _acceptable_stop():
    """A run as an acceptable stop leaves it: an iterate off the optimum."""
    run = ipopt.run_ipopt(_Rosenbrock(), {"max_iter": 3}, False, np.array([-1.0, 2.0]), *BOUNDS)
    assert run["status"] == "Maximum_Iterations_Exceeded"
    return {**run, "status": "Solved_To_Acceptable_Level"}


def test_polish_reaches_success_from_the_stop_and_counts_both():
    run = _acceptable_stop()
    opts = {"tol": 1e-10, **ipopt.POLISH_OPTIONS}
    out = ipopt.polish_run(_Rosenbrock(), run, opts, False, *BOUNDS, False)
    assert out["status"] == out["polish_status"] == "Solve_Succeeded"
    np.testing.assert_allclose(out["x"], [1.0, 1.0], atol=1e-6)
    assert out["iterations"] == run["iterations"] + out["polish_iterations"] > run["iterations"]


def test_a_failed_polish_keeps_the_acceptable_point():
    run = _acceptable_stop()
    opts = {**ipopt.POLISH_OPTIONS, "max_iter": 1}
    out = ipopt.polish_run(_Rosenbrock(), run, opts, False, *BOUNDS, False)
    assert out["status"] == "Solved_To_Acceptable_Level"
    assert out["polish_status"] == "Maximum_Iterations_Exceeded"
    np.testing.assert_array_equal(out["x"], run["x"])
    assert out["iterations"] == run["iterations"] + 1
