import numpy as np
import pytest

from hgd_mpi import sizes


def test_round_trip_within_half_a_code():
    s = np.geomspace(1e-6, 10.0, 1000)
    back = sizes.decode(sizes.encode(s))
    # Half a code step: 2**(1/2048) - 1 = 0.034 %.
    assert np.max(np.abs(back / s - 1)) <= 2 ** (1 / 2048) - 1 + 1e-12


def test_powers_of_two_are_exact_and_void_is_zero():
    assert sizes.decode(sizes.encode([2.0 ** -10, 1.0, 4.0])).tolist() == [2.0 ** -10, 1.0, 4.0]
    assert sizes.decode(np.array([0], dtype=np.uint16))[0] == 0.0


def test_codes_are_ordered_like_sizes():
    s = np.array([1e-4, 1e-3, 1.5e-3, 2e-3])
    assert np.all(np.diff(sizes.encode(s).astype(int)) > 0)


@pytest.mark.parametrize("bad", [0.0, -1e-3, np.nan, 1e12])
def test_bad_sizes_raise(bad):
    with pytest.raises(ValueError):
        sizes.encode(bad)
