import dataclasses
import numpy as np
import pytest

from donkey_latref.offline.thresholds import DecisionConfig, centred_median, smooth_segments, threshold
from donkey_latref.offline.tubs import segments


def test_centred_median_is_centred_and_shrinks_at_edges():
    v = np.arange(10, dtype=float)
    s = centred_median(v, 4)  # offsets -2..+1
    assert s[5] == np.median(v[3:7])
    assert s[0] == np.median(v[0:2])       # only the frames that exist
    assert s[9] == np.median(v[7:10])


def test_held_edges_take_the_nearest_full_window():
    v = np.arange(300, dtype=float)
    held, cut = smooth_segments(v, [slice(0, 300)], 100, hold=True), smooth_segments(v, [slice(0, 300)], 100)
    assert (held[:50] == cut[50]).all() and (held[251:] == cut[250]).all()    # offsets -50..+49
    np.testing.assert_array_equal(held[50:251], cut[50:251])
    short = np.arange(60, dtype=float)                                         # shorter than the window: as before
    np.testing.assert_array_equal(smooth_segments(short, [slice(0, 60)], 100, hold=True), centred_median(short, 100))
    with pytest.raises(ValueError, match="hold_edges"):
        DecisionConfig(hold_edges=("nonsense",))


def test_a_segment_shorter_than_the_window_is_judged_on_the_short_scale_alone(monkeypatch):
    """Its 100-frame median is of fewer frames, noisier than the full windows the spread is read off:
    judged as one, a few frames of a rare view cross the z; counted in the spread, they widen it and
    hide a blur in the long drive. A tub the owner erased many runs from: one long segment, 80 of
    15 frames, each a noisy median of its own; one of them further off."""
    from donkey_latref.offline import thresholds
    from donkey_latref.offline.thresholds import decide
    v = np.arange(180, dtype=float)
    full = smooth_segments(v, [slice(0, 60), slice(60, 180)], 100, full=True)
    assert np.isnan(full[:60]).all()                                             # 60 frames: no full window
    np.testing.assert_array_equal(full[60:], smooth_segments(v[60:], [slice(0, 120)], 100))  # 120: as before
    rng = np.random.RandomState(5)
    sharp = np.concatenate([5 + 0.05 * rng.randn(2000), np.repeat(5 + 0.03 * rng.randn(80), 15)])
    segs = [slice(0, 2000)] + [slice(2000 + k * 15, 2015 + k * 15) for k in range(80)]
    sharp[1000:1300] -= 0.04                                      # a blur in the long drive
    sharp[2105:2120] = 5 - 0.07                                   # a short segment further off
    raw = {"pcc": 0.8 + 0.01 * rng.randn(len(sharp)), "sharpness": sharp}
    cfg = DecisionConfig(signals=("pcc", "sharpness"), extend_z=0, margin_floor=1e-4, sharpness_floor=1e-4)
    out = decide(raw, segs, cfg)
    flags = out["anomaly"].astype(bool)
    assert flags[1000:1300].mean() > 0.5 and not flags[:1000].any() and not flags[1300:2000].any()
    assert not flags[2000:].any()
    assert np.isnan(out["smoothed"]["sharpness"][2000:]).all() and np.isfinite(out["short"]["sharpness"][2000:]).all()
    assert np.isfinite(decide(raw, segs, DecisionConfig(signal="pcc"))["smoothed"]["pcc"][2000:]).all()  # the paper's
    alone = decide(raw, segs, DecisionConfig(signals=("pcc", "sharpness"), extend_z=0, margin_floor=1e-4,
                                             sharpness_floor=1e-4, short_window=0))   # no 1-s scale: the cut
    assert np.isfinite(alone["decision"][2000:]).all() and alone["anomaly"][2105:2120].all()   # medians judge them
    few = {k: v[2000:] for k, v in raw.items()}                   # a tub of a few seconds: no full window to
    short = [slice(s.start - 2000, s.stop - 2000) for s in segs[1:]]   # judge against, its cut medians as before
    assert np.isfinite(decide(few, short, cfg)["smoothed"]["sharpness"]).all()
    blank = {k: np.concatenate([np.full(120, np.nan), v]) for k, v in few.items()}   # the one full segment unreadable
    cuts = [slice(0, 120)] + [slice(s.start + 120, s.stop + 120) for s in short]
    out = decide(blank, cuts, cfg)
    assert np.isfinite(out["threshold"]) and np.isfinite(out["smoothed"]["sharpness"][120:]).all()
    for k in blank:                                               # fewer values than a window in it: the same
        blank[k][:99] = few[k][:99]
    assert np.isfinite(decide(blank, cuts, cfg)["smoothed"]["sharpness"][120:]).all()
    cut = thresholds.smooth_segments                              # judged as full windows, as before:
    monkeypatch.setattr(thresholds, "smooth_segments", lambda v, s, w, hold=False, full=False: cut(v, s, w, hold))
    before = decide(raw, segs, cfg)["anomaly"].astype(bool)
    assert before[1000:1300].mean() < 0.2 and before[2105:2120].all()


def test_median_filter_erases_short_dips_and_keeps_long_ones():
    v = np.ones(400)
    v[100:130] = 0.0   # 30-frame dip: shorter than half the window
    v[250:350] = 0.0   # 100-frame dip
    s = centred_median(v, 100)
    assert s[115] == 1.0
    assert s[300] == 0.0


def test_segments_split_at_gaps_and_are_smoothed_apart():
    idx = np.array([0, 1, 2, 3, 10, 11, 12])
    segs = segments(idx)
    assert [(s.start, s.stop) for s in segs] == [(0, 4), (4, 7)]
    v = np.array([1, 1, 1, 1, 0, 0, 0], float)
    assert smooth_segments(v, segs, 100).tolist() == v.tolist()  # no smoothing across the gap


def test_nan_frames_are_ignored_by_the_filter():
    v = np.array([1.0, np.nan, 1.0, 1.0])
    assert np.all(centred_median(v, 3) == 1.0)


def test_threshold_rules():
    rng = np.random.RandomState(0)
    s = 0.8 + 0.01 * rng.randn(1000)
    assert threshold(s, DecisionConfig(rule="margin")) == pytest.approx(np.median(s) - 0.05)
    robust = threshold(s, DecisionConfig(rule="robust", z=4, signal="pcc"))
    assert np.median(s) - robust == pytest.approx(0.04, abs=0.005)  # 4 sigma of 0.01
    fused = threshold(s, DecisionConfig(rule="robust", z=4))     # the fused decision's PCC side: pcc_z 7
    assert np.median(s) - fused == pytest.approx(0.07, abs=0.008)
    with pytest.raises(ValueError):
        DecisionConfig(rule="magic")


def test_fused_decision_catches_blur_and_short_crashes_that_pcc_alone_misses():
    from donkey_latref.offline.thresholds import decide
    rng = np.random.RandomState(0)
    n = 3000
    t = np.arange(n)
    pcc = 0.8 + 0.05 * np.sin(2 * np.pi * t / 700) + 0.02 * rng.randn(n)   # turns vs straights
    sharp = 5.0 + 0.1 * np.sin(2 * np.pi * t / 900) + 0.05 * rng.randn(n)
    sharp[500:700] -= 1.5        # a film: sharper loss, PCC unchanged (blur reconstructs well)
    pcc[1500:1540] -= 0.6        # a 2-second crash: shorter than half the 100-frame window (PCC z < -7.875 at 1 s)
    segs = [slice(0, n)]
    raw = {"pcc": pcc, "sharpness": sharp}
    two = ("pcc", "sharpness")
    fused = decide(raw, segs, DecisionConfig(signals=two))["anomaly"]
    assert fused[510:690].all() and fused[1505:1535].all()
    assert fused[:480].sum() + fused[720:1480].sum() + fused[1560:].sum() == 0
    long_only = decide(raw, segs, DecisionConfig(signals=two, short_window=0))["anomaly"]
    assert long_only[1500:1540].sum() == 0          # the 100-frame median erases the crash
    pcc_only = decide(raw, segs, DecisionConfig(signal="pcc"))["anomaly"]
    assert pcc_only[510:690].sum() == 0              # PCC alone cannot see the film


def test_fused_signals_are_judged_the_way_corruption_moves_them():
    """brightness flags either way (a dark wall, a bright glare); static structure only when it rises;
    a wall as bright as the floor but of another colour on warmth or tint."""
    from donkey_latref.offline.thresholds import decide
    rng = np.random.RandomState(1)
    n = 3000
    raw = {"pcc": 0.8 + 0.01 * rng.randn(n), "sharpness": 5.0 + 0.05 * rng.randn(n),
           "brightness": 120 + 3 * rng.randn(n), "static": 0.6 + 0.02 * rng.randn(n),
           "warmth": 8 + 1.5 * rng.randn(n), "tint": 1 + 1.5 * rng.randn(n), "spots": 0.16 + 0.02 * rng.randn(n)}
    raw["brightness"][400:600] -= 40     # a dark wall fills the view
    raw["brightness"][1000:1200] += 40   # glare
    raw["static"][1600:1800] += 0.3      # drops sit on the lens
    raw["static"][2200:2400] -= 0.3      # *less* static structure than usual is not a lens problem
    raw["spots"][2200:2400] -= 0.1       # nor fewer round spots
    raw["warmth"][2500:2700] += 30       # a wooden wall, as bright as the floor
    raw["warmth"][2850:2950] += 1.0      # a little warmer light, half colour_floor: does not flag
    from donkey_latref.offline.thresholds import ALL_SIGNALS
    d = decide(raw, [slice(0, n)], DecisionConfig(signals=ALL_SIGNALS))
    flags = d["anomaly"].astype(bool)
    assert set(d["decided_by"][450:550]) <= {"brightness", "brightness@20"}     # the report says why
    assert set(d["decided_by"][1650:1750]) == {"static"}       # the spots stay as usual here
    assert set(d["decided_by"][2550:2650]) <= {"warmth", "warmth@20"}
    truth = np.zeros(n, bool)
    stretches = ((400, 600), (1000, 1200), (1600, 1800), (2500, 2700))
    for a, b in stretches:
        truth[a:b] = True
    edges = np.concatenate([np.r_[a - 5:a + 10, b - 10:b + 5] for a, b in stretches])
    inner = truth & ~np.isin(np.arange(n), edges)
    assert flags[inner].all()
    assert not flags[2200:2400].any() and not flags[2850:2950].any()
    near = np.zeros(n, bool)                     # a median spills a few frames past a stretch's ends
    for a, b in stretches:
        near[a - 15:b + 15] = True
    assert not (flags & ~near).any()
    without = decide(raw, [slice(0, n)], DecisionConfig(signals=("pcc", "sharpness")))["anomaly"]
    assert without.sum() == 0                    # nothing else in the data could have flagged them


def test_the_pcc_has_its_own_stricter_z():
    """A rare clean scene reconstructs badly: the PCC must fall further (pcc_z 7) than the image signals (z 4)."""
    from donkey_latref.offline.thresholds import decide, robust_stats, smooth_segments
    rng = np.random.RandomState(2)
    n = 2000
    raw = {"pcc": 0.8 + 0.01 * rng.randn(n), "sharpness": 5.0 + 0.05 * rng.randn(n)}
    sigma = {k: robust_stats(smooth_segments(v, [slice(0, n)], 100))[1] for k, v in raw.items()}
    # flat dips of 5.5 clean sigmas: about 4.5 robust sigmas of the curve they are part of
    raw["pcc"][400:600] = 0.8 - 5.5 * sigma["pcc"]
    raw["sharpness"][1200:1400] = 5.0 - 6.5 * sigma["sharpness"]
    smoothed = {k: smooth_segments(v, [slice(0, n)], 100) for k, v in raw.items()}
    z = {}
    for k, mid in (("pcc", 500), ("sharpness", 1300)):
        med, sig = robust_stats(smoothed[k])
        z[k] = (smoothed[k][mid] - med) / sig
    assert -4.9 < z["pcc"] < -4.1 and -4.9 < z["sharpness"] < -4.1       # both dips between z 4 and 5
    cfg = DecisionConfig(signals=("pcc", "sharpness"), short_window=0, extend_z=0, margin_floor=1e-4,
                          sharpness_floor=1e-4)
    assert cfg.pcc_z == 7.0 and cfg.z_for("pcc") == 7.0 and cfg.z_for("sharpness") == cfg.z == 4.0
    assert DecisionConfig(signal="pcc").z_for("pcc") == 4.0      # the PCC-only decision keeps z
    flags = decide(raw, [slice(0, n)], cfg)["anomaly"].astype(bool)
    assert not flags[400:600].any() and flags[1300]
    same = decide(raw, [slice(0, n)], dataclasses.replace(cfg, pcc_z=0))["anomaly"].astype(bool)
    assert same[500] and same[1300]                                # pcc_z 0: the PCC at z like the rest
    # the 1-second scale keeps the PCC as much stricter: 4.5 * 7 / 4, unless set
    assert cfg.short_z_for("pcc") == 7.875 and cfg.short_z_for("sharpness") == 4.5
    assert DecisionConfig(short_pcc_z=6.0).short_z_for("pcc") == 6.0
    assert DecisionConfig(signal="pcc").short_z_for("pcc") == 4.5
    for bad in ({"pcc_z": -1}, {"short_pcc_z": -1}):
        with pytest.raises(ValueError, match="pcc_z"):
            DecisionConfig(**bad)


def test_fused_signal_names_are_checked():
    with pytest.raises(ValueError, match="fused signals"):
        DecisionConfig(signals=("pcc", "colour"))
    with pytest.raises(ValueError, match="fused signals"):
        DecisionConfig(signals=("sharpness", "static"))     # the PCC is always part of it
    assert DecisionConfig(signals=["pcc", "static"]).to_dict()["signals"] == ["pcc", "static"]


def test_a_run_edge_snaps_to_the_step_in_its_own_signal_and_keeps_ramps_crashes_and_others_frames():
    """A sharpness run flagged 12 frames early (a smeared median next to a blurry stretch) moves in to
    the step of the per-frame values; a corruption that ramps in keeps the half of its ramp nearer the
    corrupted level; a run touching a rule's
    frame, or edge frames another signal decided, keep their edges; nothing grows."""
    from donkey_latref.offline.thresholds import snap_edges
    from donkey_latref.runs import runs
    rng = np.random.RandomState(0)
    n = 300
    x = 5.4 + 0.15 * rng.randn(n)
    x[70:88] = 3.9                                   # a naturally blurry stretch just before
    x[100:220] = 3.4 + 0.15 * rng.randn(120)         # the film
    flags = np.zeros(n, bool)
    flags[88:232] = True                             # what the smeared median flagged
    by = np.full(n, "sharpness", dtype=object)
    seg = [slice(0, n)]
    assert runs(snap_edges(flags, {"sharpness": x}, by, seg, 20)) == [(100, 220)]
    ramp = x.copy()
    ramp[100:110] = np.linspace(5.2, 3.5, 10)        # a finger moving into view over half a second
    (a, b), = runs(snap_edges(flags, {"sharpness": ramp}, by, seg, 20))
    assert 100 < a <= 107 and b == 220 and (ramp[a:110] < 4.3).all()    # its half nearer the film stays
    ruled = np.zeros(n, bool)
    ruled[232] = True                                # a crash's stuck frame touching the run
    assert runs(snap_edges(flags, {"sharpness": x}, by, seg, 20, ruled=ruled)) == [(88, 232)]
    other = by.copy()
    other[88:92] = "spots"                           # the run's first frames are another signal's
    assert runs(snap_edges(flags, {"sharpness": x}, other, seg, 20))[0][0] == 88
    small = np.zeros(n, bool)
    small[150:160] = True                            # inside the film: no step to move to, nothing grows
    assert runs(snap_edges(small, {"sharpness": x}, by, seg, 20)) == [(150, 160)]
    film = x.copy()
    film[:40] = 3.4 + np.linspace(0.0, 0.6, 40)      # a film from the segment's first frame, fading in
    first = np.zeros(n, bool)
    first[:60] = True
    assert runs(snap_edges(first, {"sharpness": film}, by, [slice(0, n)], 20))[0][0] == 0    # nothing outside
    assert runs(snap_edges(flags, {"sharpness": x}, by, seg, 0)) == [(88, 232)]              # no reach: as flagged


def test_a_lens_run_holds_on_across_the_unjudged_frames_after_it_only():
    """A run a static signal (or the summed ``lens``) decided goes on across the unjudged frames after it
    (the car stood; the drops stay on the lens), named ``lens``, up to the first judged frame, a rule's
    frame, the segment's edge or ``max_frames``. Never backwards, never a sharpness or PCC run
    (sharpness judged those frames), never into judged frames."""
    from donkey_latref.offline.thresholds import hold_unjudged
    from donkey_latref.runs import runs
    n = 100
    flags = np.zeros(n, bool)
    flags[20:40] = True
    by = np.full(n, "sharpness", dtype=object)
    by[20:40] = "spots"
    judged = np.ones(n, bool)
    judged[10:20] = judged[40:55] = False          # a stand before the run and one after it
    seg = [slice(0, n)]
    out, named = hold_unjudged(flags, by, judged, seg, 30)
    assert runs(out) == [(20, 55)] and set(named[40:55]) == {"lens"} and named[39] == "spots"
    assert not out[10:20].any()                                                     # not backwards
    lens = by.copy()
    lens[20:40] = "lens@20"
    assert runs(hold_unjudged(flags, lens, judged, seg, 30)[0]) == [(20, 55)]           # the summed evidence
    sharp = by.copy()
    sharp[20:40] = "sharpness@20"
    assert runs(hold_unjudged(flags, sharp, judged, seg, 30)[0]) == [(20, 40)]
    ruled = np.zeros(n, bool)
    ruled[47] = True
    assert runs(hold_unjudged(flags, by, judged, seg, 30, ruled=ruled)[0]) == [(20, 47)]  # stops at a rule
    assert runs(hold_unjudged(flags, by, judged, [slice(0, 45), slice(45, n)], 30)[0]) == [(20, 45)]
    assert runs(hold_unjudged(flags, by, np.ones(n, bool), seg, 30)[0]) == [(20, 40)]    # all judged: as flagged
    two = flags.copy()
    two[55:70] = True                                                               # a second run after the stand
    assert runs(hold_unjudged(two, by, judged, seg, 30)[0]) == [(20, 70)]               # one run across it
    j = judged.copy()
    j[50] = True                                                                    # judged, clean
    assert runs(hold_unjudged(two, by, j, seg, 30)[0]) == [(20, 50), (55, 70)]
    assert runs(hold_unjudged(flags, by, judged, seg, 8)[0]) == [(20, 48)]          # at most max_frames
    pcc = by.copy()
    pcc[20:40] = "pcc@20"
    assert runs(hold_unjudged(flags, pcc, judged, seg, 30)[0]) == [(20, 40)]        # a PCC run is not held


def test_extend_grows_flagged_runs_to_the_stretch_edges_and_invents_no_new_runs():
    from donkey_latref.offline.thresholds import decide, extend_runs
    rng = np.random.RandomState(1)
    n = 2000
    raw = {"pcc": 0.8 + 0.01 * rng.randn(n), "sharpness": 5.0 + 0.05 * rng.randn(n)}
    raw["sharpness"][800:910] -= 0.12     # a faint film, a little past the threshold: crossed late, left early
    raw["sharpness"][1500:1520] -= 0.08   # a wobble that never crosses: no run to extend
    segs = [slice(0, n)]
    plain = decide(raw, segs, DecisionConfig(signals=("pcc", "sharpness"), short_window=0, extend_z=0))
    grown = decide(raw, segs, DecisionConfig(signals=("pcc", "sharpness"), short_window=0))   # the default grows
    inside = slice(800, 910)
    assert plain["anomaly"][inside].mean() < grown["anomaly"][inside].mean()          # more of the stretch
    assert grown["anomaly"][1400:1700].sum() == plain["anomaly"][1400:1700].sum() == 0
    assert (grown["anomaly"] >= plain["anomaly"]).all()                                # only ever adds
    assert not set(np.flatnonzero(grown["anomaly"])) - set(range(700, 1010))         # next to the stretch
    # half maximum: a strong run grows to where its signal is half its level, not into the tails
    flags = np.zeros(12, bool)
    flags[4:7] = True
    near = np.array([-1, -3, -6, -9, -20, -20, -20, -9, -3, -1, -30, -30], float)
    assert np.flatnonzero(extend_runs(flags, near, [slice(0, 12)], 2.5)).tolist() == [4, 5, 6]
    near[[3, 7]] = -11                                     # beyond half of -20: part of the stretch
    assert np.flatnonzero(extend_runs(flags, near, [slice(0, 12)], 2.5)).tolist() == [3, 4, 5, 6, 7]
    # a faint run grows while beyond the floor z; runs stop at a segment's edge
    near = np.full(10, -3.0)
    flags = np.zeros(10, bool)
    flags[4] = True
    assert extend_runs(flags, near, [slice(0, 6), slice(6, 10)], 2.5).tolist() == [True] * 6 + [False] * 4
    with pytest.raises(ValueError):
        DecisionConfig(extend_z=5.0)         # beyond z: it would shrink, not extend


def test_static_structure_runs_shrink_to_their_half_level_and_only_their_own_frames_go():
    """A static map's run that crossed its threshold early on its window's ramp shrinks to where its term
    is half its level; a side that grew is left as grown, and a frame another signal decided stays."""
    from donkey_latref.offline.thresholds import extend_runs
    near = {"static": np.array([-1, -1, -5, -6, -20, -20, -20, -20, -6, -1, -1, -1], float),
            "sharpness": np.zeros(12)}
    flags = np.zeros(12, bool)
    flags[2:9] = True
    by = np.array(["static"] * 12, dtype=object)
    seg = [slice(0, 12)]
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by)).tolist() == list(range(2, 9))   # no shrink asked
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by, shrink=("static",))).tolist() == [4, 5, 6, 7]
    by[2] = "sharpness@20"                     # the run's first frame is another signal's: it stays, and so the rest
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by, shrink=("static",))).tolist() == [2, 3, 4, 5, 6, 7]
    by[2] = "static"
    near["static"][1] = -15                    # beyond half of -20: the run grows there, and that side stays grown
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by, shrink=("static",))).tolist() == list(range(1, 8))
    near["static"][:] = -2.0                   # nowhere beyond the floor z: the run keeps its frames, never vanishes
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by, shrink=("static",))).tolist() == list(range(2, 9))
    near["static"][:] = np.nan                 # no term at all: the same
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by, shrink=("static",))).tolist() == list(range(2, 9))


def test_a_static_ramp_at_the_edge_of_a_run_another_signal_decided_is_taken_off():
    """Film blurs the view (sharpness decides most of its run) and leaves static creases, whose centred map
    crosses first: the run's first frames are the static map's ramp. On a side the run did not grow they
    go while the static term is not beyond half its level over the run; the sharpness frames stay."""
    from donkey_latref.offline.thresholds import extend_runs
    near = {"sharpness": np.array([0, 0, 0, 0, 0, -20, -20, -20, -20, -20, 0, 0], float),
            "static": np.array([0, 0, -3, -4, -8, -12, -12, -12, -12, -12, -1, 0], float)}
    flags = np.zeros(12, bool)
    flags[2:10] = True
    by = np.array(["static"] * 5 + ["sharpness"] * 5 + ["static"] * 2, dtype=object)
    seg = [slice(0, 12)]
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by)).tolist() == list(range(2, 10))   # no shrink asked
    # half of the static term's median over the run (-12) is -6: frames 2 and 3 are the ramp, 4 is beyond it
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by, shrink=("static",))).tolist() == list(range(4, 10))
    near["static"][:] = -2.0       # nowhere beyond its floor: the static frames go, the sharpness core stays
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by, shrink=("static",))).tolist() == list(range(5, 10))
    near["sharpness"][1] = -20     # the run grows on its own signal at the start: that side stays as grown
    assert np.flatnonzero(extend_runs(flags, near, seg, 2.5, by, shrink=("static",))).tolist() == list(range(1, 10))


def test_round_spots_flag_a_shower_the_static_maximum_does_not_see():
    """A shower of small drops: the static-structure maximum hardly moves, the round spots do."""
    from donkey_latref.offline.thresholds import decide
    rng = np.random.RandomState(2)
    n = 2000
    raw = {"pcc": 0.8 + 0.01 * rng.randn(n), "sharpness": 5.0 + 0.05 * rng.randn(n),
           "static": 0.56 + 0.045 * rng.randn(n), "spots": 0.16 + 0.018 * rng.randn(n)}
    raw["spots"][800:910] += 0.15        # the drops; the maximum stays with the tape lines
    cfg = DecisionConfig(signals=("pcc", "sharpness", "static", "spots"))
    d = decide(raw, [slice(0, n)], cfg)
    flags = d["anomaly"].astype(bool)
    assert flags[810:900].all() and not flags[:760].any() and not flags[950:].any()
    assert set(d["decided_by"][820:890]) == {"spots"}
    without = decide(raw, [slice(0, n)], DecisionConfig(signals=("pcc", "sharpness", "static")))
    assert not without["anomaly"].any()


def test_a_film_no_lens_signal_sees_alone_is_flagged_by_their_summed_evidence():
    """A busy tub: each lens signal's spread is wide, and a film moves each by less than its own z (the
    sharpness down, the static structure and spots up) - together they are far off, as clean driving
    never moves them. The sum decides only where no signal alone is past its threshold."""
    from donkey_latref.offline.thresholds import decide, robust_stats, smooth_segments
    rng = np.random.RandomState(3)
    n, a, b = 2000, 800, 920

    # along the lap the scene's detail drifts: a detailed view is sharper and has more structure that
    # stays, so in their oriented z the sharpness and the static structure of a clean frame cancel
    t = np.arange(n)
    detail = 1.3 * np.sin(2 * np.pi * t / 500)
    raw = {"pcc": 0.8 + 0.01 * rng.randn(n), "sharpness": 6.7 + 0.5 * detail + 0.05 * rng.randn(n),
           "static": 0.37 + 0.07 * detail + 0.007 * rng.randn(n),
           "spots": 0.09 + 0.02 * np.sin(2 * np.pi * t / 730 + 1) + 0.002 * rng.randn(n)}
    for name, sign in (("sharpness", -1), ("static", 1), ("spots", 1)):   # 2.2 of their own sigmas each
        sigma = robust_stats(smooth_segments(raw[name], [slice(0, n)], 100))[1]
        raw[name][a:b] += sign * 2.2 * sigma
    d = decide(raw, [slice(0, n)], DecisionConfig())
    flags = d["anomaly"].astype(bool)
    assert flags[a + 10:b - 10].all() and not flags[:a - 60].any() and not flags[b + 60:].any()
    assert set(d["decided_by"][a + 10:b - 10]) == {"lens"}
    off = decide(raw, [slice(0, n)], DecisionConfig(lens_z=0.0))
    assert not off["anomaly"].any()                              # no signal alone crosses
    assert not decide({k: v[:a] for k, v in raw.items()}, [slice(0, a)], DecisionConfig())["anomaly"].any()
    one = dict(raw, spots=raw["spots"].copy())
    one["spots"][a:b] += 0.2                                     # the spots alone past their z: their run, their name
    d = decide(one, [slice(0, n)], DecisionConfig())
    assert set(d["decided_by"][a + 10:b - 10]) == {"spots"}
    with pytest.raises(ValueError, match="lens_z"):
        DecisionConfig(lens_z=-1.0)
    assert DecisionConfig(signals=("pcc", "sharpness")).lens_signals == ()      # one lens signal: no sum


def test_the_summed_lens_evidence_keeps_the_signals_floors_and_its_judged_frames():
    """A calm tub whose lens signals each move by a tenth of their floor (the smallest change that can
    flag) flags nothing, summed or not; a constant tub neither; the sum is judged only where the static
    signals are, and its median and spread are taken there."""
    from donkey_latref.offline.thresholds import decide, fused_terms, lens_term
    rng = np.random.RandomState(4)
    n, a, b = 1500, 600, 720
    cfg = DecisionConfig()
    calm = {"pcc": 0.8 + 0.01 * rng.randn(n), "sharpness": 6.0 + 1e-4 * rng.randn(n),
            "static": 0.4 + 1e-5 * rng.randn(n), "spots": 0.1 + 1e-5 * rng.randn(n)}
    for name, sign in (("sharpness", -1), ("static", 1), ("spots", 1)):
        calm[name][a:b] += sign * 0.1 * cfg.floor(name)
    d = decide(calm, [slice(0, n)], cfg)
    assert not d["anomaly"].any()
    flat = {k: np.full(n, v[0]) for k, v in calm.items()}
    assert not decide(flat, [slice(0, n)], cfg)["anomaly"].any()      # no spread at all: no division by zero
    terms = fused_terms({k: v for k, v in calm.items() if k != "pcc"}, cfg)
    judged = np.ones(n, bool)
    judged[:300] = False
    lens = lens_term(terms, cfg, judged)
    assert np.isnan(lens[:300]).all() and np.isfinite(lens[300:]).all()
    shifted = dict(terms, sharpness=terms["sharpness"].copy())
    shifted["sharpness"][:300] -= 50.0                                # unjudged frames do not move its median
    np.testing.assert_allclose(lens_term(shifted, cfg, judged)[300:], lens[300:])


def test_each_signal_z_is_a_command_line_option():
    import argparse
    from donkey_latref.cli.core import _add_decision_args, _decision_config
    from donkey_latref.errors import LatrefError
    parser = argparse.ArgumentParser()
    _add_decision_args(parser)
    cfg = _decision_config(parser.parse_args(["--spots-z", "5", "--colour-z", "6", "--pcc-z", "6.5"]))
    assert (cfg.z_for("spots"), cfg.z_for("warmth"), cfg.z_for("pcc"), cfg.z_for("static")) == (5, 6, 6.5, 3.5)
    assert "spots" in DecisionConfig().signals and DecisionConfig().z_for("spots") == 4.0
    with pytest.raises(SystemExit):                             # argparse: one line, exit 2
        parser.parse_args(["--spots-z", "0"])
    args = parser.parse_args([])
    args.spots_z = 0.0                                           # what argparse no longer lets through
    with pytest.raises(LatrefError, match="spots_z"):
        _decision_config(args)


def test_the_pcc_weighs_changing_pixels_by_default_a_fit_option_and_the_papers_mode_keeps_eq_8():
    """--pcc-pixels is learnt with the model (its weights are saved with it): `latref score` has no such
    option, so a model always scores as it was fitted."""
    import argparse
    from donkey_latref.cli.core import _add_decision_args, _add_detector_args, _decision_config
    parser = argparse.ArgumentParser()
    _add_detector_args(parser)
    _add_decision_args(parser)
    pick = lambda *argv: _decision_config(parser.parse_args(list(argv))).pcc_pixels   # noqa: E731
    assert pick() == "changing" and pick("--pcc-pixels", "all") == "all"
    assert pick("--paper") == "all" and pick("--paper", "--pcc-pixels", "changing") == "changing"
    with pytest.raises(SystemExit):
        parser.parse_args(["--pcc-pixels", "some"])
    with pytest.raises(ValueError, match="pcc_pixels"):
        DecisionConfig(pcc_pixels="some")
    scoring = argparse.ArgumentParser()
    _add_decision_args(scoring)
    with pytest.raises(SystemExit):
        scoring.parse_args(["--pcc-pixels", "all"])


def test_a_signal_with_no_value_on_the_training_tubs_is_left_out_of_the_calibration(caplog):
    """Spots need a full 20-frame static window: tubs cut into shorter segments give none, and a NaN
    calibration would make the car refuse the model."""
    from donkey_latref.offline.tub_decision import calibration
    from donkey_latref.onboard.detector import LiveDecision
    cfg = DecisionConfig(signals=("pcc", "sharpness", "spots"), short_window=0)
    rng = np.random.RandomState(0)

    class Result(object):
        smoothed = 0.8 + 0.01 * rng.randn(500)
        signals = {"sharpness": 5 + 0.1 * rng.randn(500), "spots": np.full(500, np.nan)}
        short = rules = None
    cal = calibration([Result], cfg)
    assert "sharpness" in cal and "spots" not in cal and "no spots value" in caplog.text
    assert LiveDecision(100, "fused", calibration=cal).image_signals == ("sharpness",)


def test_typical_values_are_read_off_the_frames_no_rule_flags():
    """A frozen camera's repeats sit at one value; counted, they squeeze the robust sigma that every
    other frame is judged by."""
    from donkey_latref.offline.thresholds import driving_frames, driving_reference, robust_z
    rng = np.random.default_rng(0)
    values = rng.normal(0.0, 1.0, 1000)
    frozen = np.zeros(1000, bool)
    frozen[300:700] = True
    values[frozen] = 0.0
    squeezed = robust_z(values, 1e-6)
    fair = robust_z(values, 1e-6, reference=driving_reference(frozen, 100))
    assert (squeezed[~frozen] < -3).sum() > 3 * max(1, (fair[~frozen] < -3).sum())
    assert abs(np.std(fair[~frozen]) - 1.0) < 0.1
    assert driving_reference(np.ones(1000, bool) & (np.arange(1000) > 50), 100).all()   # too few left: all

    class Result:                       # a decided tub: its indexes and what its decision read off
        indexes = np.arange(1000)
        rules = {"reference": driving_reference(frozen | (np.arange(1000) == 5), 100)}
    kept = driving_frames(Result)
    assert kept.sum() == 599 and not kept[5] and not kept[300:700].any()
    Result.rules = None
    assert driving_frames(Result).all()


def test_decide_reads_typical_values_and_the_threshold_off_the_driven_frames():
    """A car stuck for 400 of 1,000 frames (driven on, the view still), its PCC low all that while:
    the tub's threshold and typical values are read off the other frames, and the decision keeps the
    frames it read them off. A frozen camera's repeats enter no median at all."""
    from donkey_latref.offline.thresholds import decide
    rng = np.random.default_rng(1)
    n = 1000
    pcc = 0.9 + 0.01 * rng.standard_normal(n)
    pcc[300:700] = 0.6 + 0.01 * rng.standard_normal(400)
    sharpness = 5.0 + 0.1 * rng.standard_normal(n)
    progress = np.full(n, 1.0)
    progress[300:700] = 0.01
    actions = {"progress": progress, "repeat": np.full(n, 5.0), "throttle": np.full(n, 0.5)}
    cfg = dataclasses.replace(DecisionConfig(), signals=("pcc", "sharpness"))
    d = decide({"pcc": pcc, "sharpness": sharpness}, segments(np.arange(n)), cfg, actions)
    ref = d["rules"]["reference"]
    assert d["rules"]["masks"]["stuck"][300:700].all() and not ref[300:700].any() and ref.sum() >= 590
    smoothed = d["smoothed"]["pcc"]
    assert abs(d["threshold"] - threshold(smoothed[ref], cfg)) < 1e-12
    assert d["threshold"] > threshold(smoothed, cfg) + 0.01           # the stop would have pulled it down
    repeat = np.full(n, 5.0)
    repeat[301:700] = 0.0               # now the camera froze instead: each frame repeats the one before
    frozen = decide({"pcc": pcc, "sharpness": sharpness}, segments(np.arange(n)), cfg,
                    dict(actions, progress=np.full(n, 1.0), repeat=repeat))
    assert all(np.isnan(frozen["smoothed"][name][350:650]).all() for name in ("pcc", "sharpness"))
    assert (frozen["anomaly"][300:700] == 1).all() and not frozen["anomaly"][:290].any()
