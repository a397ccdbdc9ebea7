import numpy as np

from edgefbg_ros.runtime.stamps import StampTracker, StampVerdict

T0 = 1_700_000_000_000_000_000
P = 5_000_000


def feed(tracker, stamps):
    return [tracker.check(int(s)) for s in stamps]


def test_gaps_count_the_missing_frames_exactly():
    keep = np.ones(2000, bool)
    keep[[3, 4, 5, 100, 1500, 1501]] = False          # lost early, before the period is known
    keep[700:740] = False                              # and a burst of 40
    stamps = T0 + np.arange(2000)[keep] * P
    tr = StampTracker()
    assert set(feed(tr, stamps)) == {StampVerdict.OK}
    assert tr.lost == 46 and tr.period_ns == P


def test_jitter_does_not_count_as_loss():
    rng = np.random.default_rng(0)
    stamps = T0 + np.arange(5000) * P + rng.integers(0, int(0.4 * P), 5000)   # late wake-ups
    stamps[2000] += int(0.9 * P)                       # one very late frame, the next on time
    tr = StampTracker()
    feed(tr, stamps)
    assert tr.lost == 0


def test_bad_stamps_are_refused_and_do_not_move_the_stream():
    tr = StampTracker()
    got = feed(tr, [T0, T0 + P, T0 + P, T0 + P // 2, 0, T0 + 2 * P])
    assert got == [StampVerdict.OK, StampVerdict.OK, StampVerdict.DUPLICATE,
                   StampVerdict.BACKWARDS, StampVerdict.ZERO, StampVerdict.OK]
    assert tr.newest == T0 + 2 * P and tr.lost == 0


def test_a_restarted_source_and_a_pause_are_not_loss():
    tr = StampTracker()
    feed(tr, T0 + np.arange(100) * P)
    assert tr.check(T0 + 98 * P) is StampVerdict.BACKWARDS          # behind by 1 period
    assert tr.check(T0 + 10 * P) is StampVerdict.OK                 # behind by 89: a restart
    feed(tr, T0 + np.arange(11, 50) * P)
    assert tr.check(T0 + 50 * P + 3_000_000_000) is StampVerdict.OK  # 3 s later: a pause
    assert (tr.resets, tr.pauses, tr.lost) == (1, 1, 0)


def test_age_counts_from_the_stamp_only_on_the_same_clock():
    tr = StampTracker()
    assert tr.age_ns(T0, T0 + 7_000_000) == 7_000_000
    assert tr.age_ns(T0, T0 + 5_000_000_000) == 0      # a recorded stamp: from arrival
    assert tr.age_ns(T0 + 1000, T0) == 0               # a clock ahead of ours


def test_heavy_loss_in_runs_is_counted_exactly():
    """A burst into a 5-deep reader: runs of up to 5 consecutive frames, most gaps lossy."""
    rng = np.random.default_rng(1)
    keep, k = [], 0
    while k < 20000:
        run = rng.integers(1, 6)
        keep.extend(range(k, min(k + run, 20000)))
        k += run + rng.integers(1, 40)
    stamps = T0 + np.asarray(keep) * P
    tr = StampTracker()
    feed(tr, stamps)
    assert tr.lost == keep[-1] + 1 - len(keep) and tr.period_ns == P
