"""A lens stretch's flagged run ends where the stretch does, on a real tub where the static map ramps in early."""
import numpy as np
import pytest

from shared_tubs import CUPS, VINYL, YUKI

needs_yuki = pytest.mark.skipif(not YUKI.is_dir(), reason="../shared/tubs/yuki_carpet_dark is absent")
needs_cups = pytest.mark.skipif(not CUPS.is_dir(), reason="../shared/tubs/cl3m3nt_cups_home is absent")
needs_vinyl = pytest.mark.skipif(not VINYL.is_dir(), reason="../shared/tubs/tlz_vinyl_blacktape is absent")


def _yuki_with_film(start=2320, n=1320, a=521, b=641):
    """n live frames of the dark carpet tub from ``start`` at model size, plastic film over [a, b) (the
    injected profile's yuki-plastic-d1 stretch and look), and the rules' inputs."""
    from donkey_latref.evaluation.corruptions import PlasticFilm
    return _with_lens(YUKI, PlasticFilm(strength=0.393422, seed=6447000), start, n, a, b)


def _as_recorded(rgb):
    """The frame as a tub holds it: donkeycar's Tub writes each image as a JPEG through PIL."""
    import io
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG")
    return np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))


def _with_lens(tub, effect, start, n, a, b, recorded=False):
    """n live frames of ``tub`` from ``start`` at model size, ``effect`` on the lens over [a, b), and the
    rules' inputs. ``recorded``: each frame written and read back as a tub copy does (the benchmark's)."""
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.features import motion_signals
    from donkey_latref.offline.tub_frames import driven_throttles
    from donkey_latref.offline.tubs import open_tub
    index = open_tub(tub)
    live = np.flatnonzero(index.live)[start:start + n]
    contract = FrameContract()
    frames = []
    for k, i in enumerate(live):
        f = cv2.cvtColor(cv2.imread(index.images[i]), cv2.COLOR_BGR2RGB)
        f = effect.apply(f, k - a) if a <= k < b else f
        frames.append(contract.resize(_as_recorded(f) if recorded else f))
    frames = np.stack(frames)
    positions, segment = np.arange(n), [slice(0, n)]
    actions = motion_signals(frames, positions, segment)
    actions["throttle"] = driven_throttles(index)[live]
    return frames, positions, segment, actions


def _signals(frames, positions, segment, cfg):
    """The default's image signals of ``frames`` against their own static maps, the PCC held constant
    (the image signals decide)."""
    from donkey_latref.offline.features import image_signals, static_baselines
    baseline, spots_baseline = static_baselines(frames, positions, segment, cfg.static_window, cfg.spots_window)
    raw = image_signals(frames, positions, segment, baseline, cfg.static_window, spots_window=cfg.spots_window,
                        spots_baseline=spots_baseline)
    raw = {name: raw[name] for name in cfg.image_signals}
    raw["pcc"] = np.full(len(frames), 0.9)
    return raw


def _drops_on(tub, drops, a, b):
    """The default's decision on 1,320 live frames of ``tub`` from 2320 (the injected profile's
    datasets) with ``drops`` over [a, b): a function that decides again (after a monkeypatch) and
    returns the flagged runs overlapping the stretch and the whole decision."""
    from donkey_latref.offline.thresholds import DecisionConfig, decide
    from donkey_latref.runs import runs
    frames, positions, segment, actions = _with_lens(tub, drops, 2320, 1320, a, b)
    cfg = DecisionConfig()
    raw = _signals(frames, positions, segment, cfg)

    def decided():
        d = decide(raw, segment, cfg, actions)
        return [(s, e) for s, e in runs(d["anomaly"] == 1) if s < b and e > a], d
    return decided


@needs_yuki
def test_a_film_run_starts_and_ends_with_its_stretch_not_half_a_static_window_outside(monkeypatch):
    """The static map is read over a centred 20-frame window: it ramps up over the 10 frames before the
    film, and on a dark tub the film's creases are so strong that the first frames of that ramp cross the
    threshold. The run then shrinks to where its signal is half its level: the stretch's own edges."""
    from donkey_latref.offline import thresholds
    from donkey_latref.offline.thresholds import DecisionConfig, decide
    from donkey_latref.runs import runs
    a, b = 521, 641
    frames, positions, segment, actions = _yuki_with_film(a=a, b=b)
    cfg = DecisionConfig()
    raw = _signals(frames, positions, segment, cfg)

    def film_run():
        d = decide(raw, segment, cfg, actions)
        flagged = runs(d["anomaly"] == 1)
        film = [(s, e) for s, e in flagged if s < b and e > a]
        assert len(film) == 1, flagged
        lens = [(s, e) for s, e in flagged if set(map(str, d["decided_by"][s:e])) & {"static", "spots"}]
        assert lens == film, lens                    # no other lens run (the rules flag the car standing)
        return film[0], set(str(x) for x in d["decided_by"][film[0][0]:film[0][1]])

    (s, e), by = film_run()
    assert by <= {"static", "spots"}, by
    assert a - 2 <= s <= a + 2 and b - 2 <= e <= b + 2, (s, e)   # the stretch's own edges
    monkeypatch.setattr(thresholds, "SHRINKING_RUNS", ())
    (s0, e0), _ = film_run()                                     # the same decision, runs left as they cross
    assert s0 <= a - 5 and e0 >= b + 3, (s0, e0)                 # half a static window outside


@needs_vinyl
def test_drops_stay_flagged_while_the_car_slows_through_a_corner(monkeypatch):
    """Sharp drops on tlz (the injected profile's tlz-raindrop-d1 stretch and look): 12 frames in the
    middle of the stretch, the car slows in a corner and the static signals go unjudged. The drops do
    not leave the lens there: the stretch is one flagged run; without the hold it is two."""
    from donkey_latref.evaluation.corruptions import Raindrops
    from donkey_latref.offline import thresholds
    a, b = 476, 596
    drops = Raindrops(count=15, radius_min=0.0314572, radius_max=0.122836, speed=0.574026, seed=836000)
    drop_runs = _drops_on(VINYL, drops, a, b)
    found, d = drop_runs()
    judged, named = d["rules"]["judged"], d["decided_by"]
    assert len(found) == 1 and found[0][0] <= a + 2 and found[0][1] >= b - 2, found
    blind = [k for k in range(a, b) if not judged[k]]
    assert len(blind) >= 8                                       # the corner the static signals cannot judge
    assert set(str(named[k]) for k in blind) <= {"static", "spots", "sharpness", "lens"}
    monkeypatch.setattr(thresholds, "hold_unjudged", lambda flags, by, *args, **kw: (flags, by))
    without, _ = drop_runs()
    assert len(without) == 2, without                            # split at the corner


@needs_cups
def test_drops_stay_flagged_while_the_car_stands_after_them(monkeypatch):
    """Sharp drops on cups (the injected profile's cups-raindrop-d1 stretch and look): from 326 the car
    stands against the cups, the static signals go unjudged, and the stretch's last 9 frames were left
    clean. The drops are still on the lens: the run holds on across the stand up to the reverse that
    ends it (a rule's frame), and no further; without the hold it ends where judging stopped."""
    from donkey_latref.evaluation.corruptions import Raindrops
    from donkey_latref.offline import thresholds
    a, b = 215, 335
    drops = Raindrops(count=26, radius_min=0.0377994, radius_max=0.0810101, speed=1.18889, seed=5650000)
    drop_runs = _drops_on(CUPS, drops, a, b)

    def drop_run():
        found, d = drop_runs()
        assert len(found) == 1, found
        return found[0], d

    (s, e), d = drop_run()
    from donkey_latref.onboard import driving
    judged = d["rules"]["judged"]
    ruled = driving.name_frames(d["rules"]["masks"], len(judged)) != ""     # the frames a rule flags
    stand = [k for k in range(b - 20, b) if not judged[k]]
    assert len(stand) >= 8                                       # the stand the static signals cannot judge
    assert s <= a + 12 and e >= b, (s, e)
    assert set(str(x) for x in d["decided_by"][stand]) == {"lens"}
    held_to = next(k for k in range(b, len(judged)) if ruled[k] or judged[k])
    assert ruled[held_to] and e >= held_to                       # up to the reverse, a rule's own run
    after = [k for k in range(held_to, len(judged)) if not judged[k] and not ruled[k]]
    assert after and not (d["anomaly"][after] == 1).any()        # unjudged again after the rule: not held
    monkeypatch.setattr(thresholds, "hold_unjudged", lambda flags, by, *args, **kw: (flags, by))
    (s0, e0), _ = drop_run()
    assert e0 <= stand[0] + 1, (s0, e0)                          # ends where judging stopped


@needs_yuki
def test_a_film_run_snaps_to_the_step_in_sharpness_not_to_a_smeared_median(monkeypatch):
    """Family B's film on yuki's second draw (its look and stretch): next to a naturally blurry stretch
    the 100-frame median of sharpness stays past its threshold 12 frames after the film (it crossed 14
    frames before it while the tub's stops counted in its typical value). The run's edges snap to the
    step in the per-frame sharpness: the stretch's own."""
    import zlib
    from donkey_latref.evaluation.heldout_lens_b import random_lens_b
    from donkey_latref.offline import thresholds
    from donkey_latref.offline.thresholds import DecisionConfig, decide
    from donkey_latref.runs import runs
    a, b = 409, 529
    film = random_lens_b("film_b", zlib.crc32(b"yuki-film_b-d1") % 10000 * 1000)     # that dataset's draw
    frames, positions, segment, actions = _with_lens(YUKI, film, 2320, 1320, a, b, recorded=True)
    cfg = DecisionConfig()
    raw = _signals(frames, positions, segment, cfg)

    def film_run():
        flagged = runs(decide(raw, segment, cfg, actions)["anomaly"] == 1)
        found = [(s, e) for s, e in flagged if s < b and e > a]
        assert len(found) == 1, flagged
        return found[0]

    s, e = film_run()
    # the end snaps in from 12 frames after the film to 8: the scene it gives way to is blurry too
    assert a - 2 <= s <= a + 3 and b - 2 <= e <= b + 8, (s, e)
    monkeypatch.setattr(thresholds, "snap_edges", lambda flags, *args, **kw: flags)
    s0, e0 = film_run()
    assert e0 >= b + 10 and e0 > e, (s0, e0)                     # the smeared median's end
