"""Per-env counter-based streams: a pure-Python SplitMix64 reference, uniformity, independence
of envs and purposes, counters, and draws that do not depend on which envs share a call."""

from __future__ import annotations

import numpy as np
import pytest

from tagrl.random_streams import EnvStreams, stream_key

MASK = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15


def mix(z: int) -> int:
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def reference(key: int, env_id: int, position: int, bits: int) -> float:
    """Output number position + 1 of SplitMix64 seeded with mix(key ^ mix(env_id + golden))."""
    seed = mix(key ^ mix((env_id + GOLDEN) & MASK))
    z = mix((seed + (position + 1) * GOLDEN) & MASK)
    return ((z >> (64 - bits)) + 0.5) * 2.0**-bits


@pytest.mark.parametrize(("dtype", "bits"), [(np.float64, 52), (np.float32, 23)])
def test_draws_equal_the_python_reference(dtype, bits):
    streams = EnvStreams(7, "policy", np.array([0, 3, 12345678901]))
    streams.counters[:] = [0, 5, 2**40]
    counters = streams.counters.copy()
    out = streams.draw(4, dtype=dtype)
    assert out.dtype == dtype
    key = int(stream_key(7, "policy"))
    for e, env_id in enumerate([0, 3, 12345678901]):
        for k in range(4):
            expected = reference(key, env_id, int(counters[e]) * 4 + k, bits)
            assert out[e, k] == np.asarray(expected, dtype), (e, k)
    np.testing.assert_array_equal(streams.counters, counters + 1)


def test_uniform_and_independent():
    streams = EnvStreams(0, "env-start", np.arange(2000))
    u = np.concatenate([streams.draw(8) for _ in range(25)], axis=1)  # [2000, 200]
    assert 0.0 < u.min() and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.002 and abs(u.var() - 1.0 / 12.0) < 0.001
    counts = np.histogram(u, bins=20, range=(0, 1))[0]
    chi2 = ((counts - u.size / 20) ** 2 / (u.size / 20)).sum()
    assert chi2 < 43.8  # 99.9th percentile of chi-square with 19 degrees of freedom
    for a, b in [(u[:-1], u[1:]), (u[:, :-1], u[:, 1:])]:  # neighbouring envs, draws: 400k
        assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 0.01
    policy = EnvStreams(0, "policy", np.arange(2000))
    other = np.concatenate([policy.draw(8) for _ in range(25)], axis=1)
    assert abs(np.corrcoef(u.ravel(), other.ravel())[0, 1]) < 0.01  # ~6 sigma at 400k draws
    assert not np.array_equal(EnvStreams(1, "env-start", np.arange(4)).draw(3),
                              EnvStreams(0, "env-start", np.arange(4)).draw(3))


@pytest.mark.parametrize(("dtype", "bits"), [(np.float64, 52), (np.float32, 23)])
def test_extreme_draws_stay_inside_0_1(dtype, bits):
    """(n + 0.5) / 2^bits for the smallest and largest n is exact in the output type."""
    for n in (0, 2**bits - 1):
        u = np.asarray((n + 0.5) * 2.0**-bits, dtype)
        assert 0.0 < u < 1.0 and float(u) == (n + 0.5) * 2.0**-bits
    streams = EnvStreams(3, "policy", np.arange(4096))
    u = np.concatenate([streams.draw(64, dtype=dtype) for _ in range(8)])
    assert 0.0 < u.min() and u.max() < 1.0
    assert np.isfinite(-np.log(-np.log(u))).all()  # Gumbel noise stays finite


def test_a_stream_depends_only_on_its_env():
    """An env's draws do not change with the other envs in the call, nor with the draws those
    envs made; `advance` moves only the chosen counters; reseed restarts."""
    whole = EnvStreams(5, "target-walk", np.arange(10))
    part = EnvStreams(5, "target-walk", np.array([7, 2]))
    mask = np.arange(10) % 3 == 0
    a = whole.draw(3, advance=mask)
    np.testing.assert_array_equal(part.draw(3), a[[7, 2]])
    np.testing.assert_array_equal(whole.counters, mask.astype(np.int64))
    again = whole.draw(3)
    np.testing.assert_array_equal(again[~mask], a[~mask])  # not advanced: the same draw
    assert not np.array_equal(again[mask], a[mask])
    whole.reseed(5)
    np.testing.assert_array_equal(whole.draw(3), a)
