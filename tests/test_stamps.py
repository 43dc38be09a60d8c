"""vs_common.stamps: what a node makes of a message's stamp before it trusts it."""
from types import SimpleNamespace

import pytest

from vs_common.stamps import NS_PER_S, ahead_problem, age_problem, stamp_ns


def test_a_stamp_is_nanoseconds_and_a_malformed_one_is_refused_by_its_fault():
    assert stamp_ns(SimpleNamespace(sec=3, nanosec=5)) == 3 * NS_PER_S + 5
    with pytest.raises(ValueError, match="negative"):
        stamp_ns(SimpleNamespace(sec=-1, nanosec=0))
    with pytest.raises(ValueError, match=r"outside \[0, 1e9\)"):
        stamp_ns(SimpleNamespace(sec=0, nanosec=NS_PER_S))


def test_data_too_old_or_too_far_ahead_is_not_fresh_and_says_by_how_much():
    limit = NS_PER_S // 2
    assert age_problem(limit, limit, "cmd is") is None and age_problem(-limit, limit, "cmd is") is None
    assert age_problem(limit + 1, limit, "cmd is") == "cmd is 0.500 s old (limit 0.5 s)"
    assert age_problem(-2 * NS_PER_S, limit, "features are") == "features are stamped 2.000 s in the future (limit 0.5 s)"


def test_only_a_stamp_further_ahead_than_allowed_is_refused_as_ahead():
    now, limit = 100 * NS_PER_S, NS_PER_S // 10
    assert ahead_problem(now + limit, now, limit, "it is") is None
    assert ahead_problem(now - 50 * NS_PER_S, now, limit, "it is") is None  # old: for the reader to judge
    assert ahead_problem(now + 3 * NS_PER_S, now, limit, "it is") == "it is stamped 3.000 s in the future (limit 0.1 s)"
