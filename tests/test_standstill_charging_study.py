"""studies/standstill_charging.py --quick: the option off and on, per strategy."""

import pandas as pd


def test_quick_study_compares_the_option_off_and_on(run_quick_study):
    table = pd.read_csv(run_quick_study("standstill_charging") / "standstill_charging.csv")
    assert len(table) == 2 * 2 * 3  # cycles x (off, on) x strategies
    off = table[~table["standstill_charging"]]
    assert (off["change_pct"].dropna() == 0.0).all()  # the reference is itself
    # the option only adds candidates at rest, so DP with it can never need more fuel than
    # without it beyond its grid's interpolation noise (0.5 % on the coarse grid)
    dp = table[(table["strategy"] == "dp") & table["status"].eq("ok")]
    on = dp[dp["standstill_charging"]]
    assert (on["change_pct"].dropna() <= 0.5).all()
