"""The hostile-input table of hostile.py, one pytest parameter per case: each raises the
Exception subclass it names (never a PanicException or a crash) or returns its documented
result. `python python/tests/hostile.py` prints the table."""
import pytest

from hostile import CASES, Fixtures, expected, run


@pytest.fixture(scope="module")
def fx():
    return Fixtures()


def test_the_table_is_large_enough():
    assert len(CASES) >= 40, len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[f"{e} / {n}" for e, n, _, _ in CASES])
def test_hostile_input(case, fx):
    ok, outcome = run(case, fx)
    assert ok, f"{case[0]} with {case[1]}: expected {expected(case)}, got {outcome}"
