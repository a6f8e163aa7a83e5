"""Philox4x32-10 against Random123's published known-answer vectors
(kat_vectors: counter[4] key[2] -> output[4])."""
import numpy as np
import pytest

from hgd_mpi.rng import philox4x32, philox_block, seed_key

KAT = [
    (10, (0x00000000, 0x00000000, 0x00000000, 0x00000000), (0x00000000, 0x00000000),
     (0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8)),
    (10, (0xffffffff, 0xffffffff, 0xffffffff, 0xffffffff), (0xffffffff, 0xffffffff),
     (0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd)),
    (10, (0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344), (0xa4093822, 0x299f31d0),
     (0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1)),
    (7, (0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344), (0xa4093822, 0x299f31d0),
     (0x4dfccaba, 0x190a87f0, 0xc47362ba, 0xb6b5242a)),
]


@pytest.mark.parametrize("rounds,ctr,key,expected", KAT)
def test_known_answer_vectors(rounds, ctr, key, expected):
    out = philox4x32(*ctr, *key, rounds)
    assert tuple(int(w) for w in out) == expected


def test_vectorised_block_matches_scalar():
    counters = np.array([c for _, c, _, _ in KAT[:3]], dtype=np.uint32)
    # Same key for all rows: use the third vector's key and check row 2.
    out = philox_block(counters, 0xa4093822, 0x299f31d0)
    assert tuple(int(w) for w in out[2]) == KAT[2][3]


def test_words_are_uniform():
    # 4 * 20000 words; each decile should hold 10 % +- 5 sigma (sigma = 0.034 %).
    counters = np.zeros((20000, 4), dtype=np.uint32)
    counters[:, 0] = np.arange(20000)
    words = philox_block(counters, *seed_key(12345)).ravel().astype(np.float64) / 2**32
    hist, _ = np.histogram(words, bins=10, range=(0, 1))
    frac = hist / words.size
    sigma = np.sqrt(0.1 * 0.9 / words.size)
    assert np.all(np.abs(frac - 0.1) < 5 * sigma)


def test_seed_key_splits_64_bits():
    assert seed_key(0x0123456789ABCDEF) == (0x89ABCDEF, 0x01234567)
