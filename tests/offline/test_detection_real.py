"""The detector on real tubs: office frames with a wall close-up, a plastic film or raindrops on the lens."""
import numpy as np
import pytest

from shared_tubs import OFFICE, load_script, needs_shared
from donkey_latref.evaluation.tub_subset import copy_subset, occlusion
from shared_tubs import latref_main as latref      # the command's main(), in this process

START, N, A, B = 4000, 1500, 700, 850


def clean_and_count(tub, a, b, *options):
    """`latref clean TUB OPTIONS` -> (recall, precision, flags more than 40 frames from the stretch a..b-1)."""
    rc, out, err = latref("clean", tub, "--quiet", *options)
    assert rc == 0, err
    assert "flagged" in out
    rows = np.genfromtxt(tub / "latref" / "scores.csv", delimiter=",", names=True)
    truth = (rows["_index"] >= a) & (rows["_index"] < b)
    pred = rows["anomaly"] == 1
    tp = (truth & pred).sum()
    far = (rows["_index"] < a - 40) | (rows["_index"] >= b + 40)
    return tp / truth.sum(), tp / max(pred.sum(), 1), int((pred & far).sum())


def frozen_between(a, b, ring=1, torn=0):
    """A copy_subset transform: the camera keeps sending position ``a``'s image up to position b-1, or
    (``ring`` > 1) the images of positions a .. a+ring-1 in turn, as a stalled driver cycling through
    its buffers; ``torn`` > 0: with a band that many rows high of the live frame in it, at a place that
    moves from frame to frame (a stalled driver updating part of its buffer)."""
    held = []

    def freeze(k, frame):
        if a <= k < a + ring:
            held.append(frame)
        if not a <= k < b:
            return frame
        out = held[(k - a) % ring].copy()
        if torn:
            top = (17 * k) % (frame.shape[0] - torn)
            out[top:top + torn] = frame[top:top + torn]
        return out
    return freeze


def lens_subset(tub, lens, a, b):
    """1,000 office frames from record 6000 with ``lens`` over subset positions a..b-1."""
    copy_subset(OFFICE, tub, 6000, 1000, transform=lambda k, f: lens.apply(f, k - a) if a <= k < b else f)
    return tub


@needs_shared
def test_clean_flags_a_contiguous_occlusion_with_high_recall_and_precision(tmp_path):
    tub = tmp_path / "tub"
    copy_subset(OFFICE, tub, START, N, transform=lambda k, f: occlusion(f, k) if A <= k < B else f)
    recall, precision, _ = clean_and_count(tub, A, B, "--steps", "200")
    print("recall %.3f precision %.3f" % (recall, precision))
    assert recall >= 0.9 and precision >= 0.9


@needs_shared
def test_fused_signal_flags_a_plastic_film_stretch(tmp_path):
    """Film reconstructs as well as clean frames; its loss of sharpness is what gives it away."""
    from donkey_latref.evaluation.corruptions import PlasticFilm
    a, b = 400, 520
    tub = lens_subset(tmp_path / "film", PlasticFilm(strength=0.8, seed=1), a, b)
    recall, precision, _ = clean_and_count(tub, a, b, "--steps", "150", "--decision", "fused")
    print("fused film recall %.3f precision %.3f" % (recall, precision))
    assert recall >= 0.9 and precision >= 0.9


@needs_shared
def test_static_structure_flags_raindrops_that_pcc_and_sharpness_miss(tmp_path):
    """Drops barely move the PCC or the sharpness of a frame; they stay put while the scene moves."""
    from donkey_latref.evaluation.corruptions import Raindrops
    a, b = 400, 530
    tub = lens_subset(tmp_path / "rain", Raindrops(count=12, seed=1), a, b)
    # a step budget, as the default trains: a CAE left at a few dozen updates reconstructs the tub's
    # first, rarer scenes badly enough for the PCC to flag them
    r, p, far_flags = clean_and_count(tub, a, b, "--steps", "150")
    print("default: raindrop recall %.3f precision %.3f, %d flags far from the stretch" % (r, p, far_flags))
    # the flags run on past the stretch for up to ~30 frames (the 100-frame median's edge on a
    # 130-frame stretch; measured 403-561 for 400-529), hence the precision bound; none elsewhere
    assert r >= 0.9 and p >= 0.75 and far_flags == 0
    signals = np.genfromtxt(tub / "latref" / "signals.csv", delimiter=",", names=True)
    assert "static_smoothed" in signals.dtype.names
    import json
    by = json.loads((tub / "latref" / "summary.json").read_text())["flagged_by"]
    still = {"static", "spots"}                    # the two signals read off the static-structure map
    assert set(by["spans"]) <= still and max(by["frames"], key=by["frames"].get) in still
    r_without, _, _ = clean_and_count(tub, a, b, "--epochs", "2", "--signals", "pcc,sharpness,brightness")
    assert r_without < 0.1


@needs_shared
@pytest.mark.parametrize("ring, torn", [(1, 0), (2, 0), (1, 12)])
def test_a_frozen_camera_is_caught_by_the_frozen_rule(tmp_path, ring, torn):
    """A camera that keeps sending its last frame (or its last two in turn, or its last with a band of
    live rows torn into it) reconstructs like any other frame; no running camera sends an image it sent
    within the last four frames again, or most of one, for a quarter of a second."""
    a, b = 400, 550
    tub = tmp_path / "frozen"
    copy_subset(OFFICE, tub, 6000, 1000, transform=frozen_between(a, b, ring, torn))
    r, p, far = clean_and_count(tub, a, b, "--steps", "150")
    import json
    by = json.loads((tub / "latref" / "summary.json").read_text())["flagged_by"]
    print("frozen camera (a ring of %d, %d rows torn): recall %.3f precision %.3f, by %s" % (ring, torn, r, p, by))
    # the ring's own frames are new images: its repeats begin with its second round
    assert r >= 1.0 - (ring - 1) / (b - a) and p == 1.0 and far == 0 and by["spans"] == ["frozen"]


def truncated_between(a, b):
    """A copy_subset transform: from position a to b-1 three frames in four are a USB webcam's MJPEG
    frames that lost their last packets (the JPEG cut at 35-75 % of its bytes, closed, decoded by
    libjpeg: a grey tail); the fourth comes whole."""
    import cv2

    def cut(k, frame):
        if not a <= k < b or k % 4 == 3:
            return frame
        data = cv2.imencode(".jpg", frame[..., ::-1])[1].tobytes()
        part = data[:int(len(data) * (0.35 + 0.02 * (k % 20)))] + b"\xff\xd9"
        return cv2.imdecode(np.frombuffer(part, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].copy()
    return cut


@needs_shared
def test_a_webcam_that_loses_the_end_of_its_frames_is_flagged_unwritten(tmp_path):
    """The stretch is flagged `unwritten`, one run: its truncated frames, the whole ones between them (a
    failing link) and the rule's hold of 3 frames after the last, and nothing of the drive around it."""
    a, b = 250, 370
    tub = tmp_path / "truncated"
    copy_subset(OFFICE, tub, 6000, 600, transform=truncated_between(a, b))
    rc, out, err = latref("clean", tub, "--quiet", "--steps", "150")
    assert rc == 0, err
    rows = np.genfromtxt(tub / "latref" / "scores.csv", delimiter=",", names=True)
    k = rows["_index"].astype(int)
    broken = (k >= a) & (k < b) & (k % 4 != 3)
    flagged = rows["anomaly"] == 1
    import json
    by = json.loads((tub / "latref" / "summary.json").read_text())["flagged_by"]
    print("truncated frames: %d of %d flagged, %d others, by %s" % ((flagged & broken).sum(), broken.sum(),
                                                                  (flagged & ~broken).sum(), by))
    last = max(j for j in range(a, b) if j % 4 != 3)              # the last truncated frame
    assert flagged[broken].all() and not flagged[(k < a) | (k > last + 3)].any()
    assert by["spans"] == ["unwritten"] and by["frames"] == {"unwritten": last + 3 - a + 1}


@needs_shared
def test_an_exposure_that_hunts_is_flagged_hunting(tmp_path):
    """Office's light halved and given back every 3 frames from position 250 to 330 (an auto-exposure
    loop overshooting back and forth): flagged `hunting` from its first turn back to the rule's hold of
    10 frames after its last, one run, and nothing of the drive around it."""
    a, b = 250, 330

    def hunt(k, frame):
        if a <= k < b and (k - a) // 3 % 2 == 0:
            return (frame // 2).astype(np.uint8)
        return frame
    tub = tmp_path / "hunting"
    copy_subset(OFFICE, tub, 6000, 600, transform=hunt)
    rc, out, err = latref("clean", tub, "--quiet", "--steps", "150")
    assert rc == 0, err
    import json
    rows = np.genfromtxt(tub / "latref" / "scores.csv", delimiter=",", names=True)
    k = rows["_index"].astype(int)
    flagged = rows["anomaly"] == 1
    by = json.loads((tub / "latref" / "summary.json").read_text())["flagged_by"]
    print("hunting exposure: %d of %d frames flagged, %d outside, by %s" % (
        (flagged & (k >= a) & (k < b)).sum(), b - a, (flagged & ((k < a) | (k >= b))).sum(), by))
    last = max(j for j in range(a, b) if (j - a) // 3 % 2 == 0) + 1       # the last turn: light given back
    assert flagged[(k >= a + 3) & (k <= last + 10)].all() and not flagged[(k < a) | (k > last + 10)].any()
    assert by["spans"] == ["hunting"]


@needs_shared
def test_a_hood_and_fisheye_corners_in_every_frame_are_not_flagged_but_drops_still_are(tmp_path):
    """Structure the camera always sees (its car's hood, a fisheye lens's black corners) stays while the
    scene moves, like dirt on the lens, but in every frame: the static-structure signals judge against
    the tub's own per-pixel baseline, and the PCC gives pixels that never change no weight; so it is no
    event, and drops over it are still found."""
    from donkey_latref.evaluation.corruptions import Raindrops
    overlays = load_script("docs/research/scripts/camera_overlays.py")
    a, b = 400, 530
    drops = Raindrops(count=12, seed=1)

    def camera(k, f):
        f = overlays.hood(k, f)
        return overlays.fisheye(k, drops.apply(f, k - a) if a <= k < b else f)
    tub = tmp_path / "hood"
    copy_subset(OFFICE, tub, 6000, 1000, transform=camera)
    r, p, far = clean_and_count(tub, a, b, "--steps", "150")
    print("under a hood and fisheye corners: drops recall %.3f precision %.3f, %d far flags" % (r, p, far))
    assert r >= 0.9 and p >= 0.75 and far == 0


@needs_shared
def test_a_long_frozen_camera_does_not_squeeze_the_spread_the_rest_is_judged_by(tmp_path):
    """20 s of one repeated image in a yuki stretch: its signals repeat one value, which narrowed the
    spread the tub's driving was judged by, and a blurry second of normal driving was flagged on eight
    laps. Each tub's typical values are read off the frames no physical rule flags, and no signal
    smooths its neighbours with a frozen camera's repeats: outside the freeze only the car's own
    stops (throttle released) are flagged."""
    from shared_tubs import YUKI
    a, b = 800, 1200
    tub = tmp_path / "frozen"
    copy_subset(YUKI, tub, 1000, 2000, transform=frozen_between(a, b))
    rc, out, err = latref("clean", tub, "--quiet", "--steps", "150")
    assert rc == 0, err
    import json
    summary = json.loads((tub / "latref" / "summary.json").read_text())
    rows = np.genfromtxt(tub / "latref" / "scores.csv", delimiter=",", names=True)
    frozen = (rows["_index"] >= a) & (rows["_index"] < b)
    assert (rows["anomaly"][frozen] == 1).all()
    print(summary["flagged_by"])
    assert set(summary["flagged_by"]["frames"]) == {"frozen", "not_driving"}
