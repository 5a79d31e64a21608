"""Record a simulated driving session as a real DonkeyCar tub v2, with ground truth.

The tub is written by donkeycar's own ``Tub`` (inputs ``cam/image_array``,
``user/angle``, ``user/throttle``, ``user/mode``), so every donkeycar and
latref tool reads it like a tub from a car. The truth goes beside it, in
``TUB/latref/truth.csv`` (``_index,label,kind,cte,phase``; label 1 = corrupted,
phase = a wall hit's phase), which no detector reads. ``TUB/latref/session.json`` says how the session was
made; ``--overhead`` adds the ceiling-camera video and its calibration.
"""
import contextlib
import csv
import io
import json
import os
import shutil
import time

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.record_clock import FRAME_MS, record_clock
from donkey_latref.evaluation.sim import schedule
from donkey_latref.evaluation.sim.driver import Crash, ExpertDriver
from donkey_latref.evaluation.sim.simulator import Simulator
from donkey_latref.evaluation.sim.track import LAYOUTS
from donkey_latref.fsutil import is_writable, nearest_existing
from donkey_latref.sidecar import (FOLDER, OVERHEAD_CALIBRATION_JSON, OVERHEAD_MP4, SESSION_JSON, TRUTH_CSV,
                                   refuse_tub_path)

TUB_INPUTS = ["cam/image_array", "user/angle", "user/throttle", "user/mode"]
TUB_TYPES = ["image_array", "float", "float", "str"]
TRUTH_COLUMNS = ["_index", "label", "kind", "cte", "phase"]
#: what a recording of this code holds (2: crash phases, the recovery labelled clean; frozen; lag):
#: a benchmark that keys its cached sessions on it records them again when it changes
RECORDING_VERSION = 2
#: steering lag of a late-reacting driver: 0.3-1 s at 20 Hz
LAG_FRAMES = (6, 20)
DEFAULT_LAYOUTS = ("bean", "wiggle", "hairpin", "oval")


def check_args(out, frames, corruption, ratio, layout=None, overwrite=False):
    """Refuse bad recording arguments with one clear LatrefError line (nothing is written)."""
    if corruption not in schedule.CORRUPTIONS:
        raise LatrefError("unknown corruption %r; choose one of %s" % (corruption, ", ".join(schedule.CORRUPTIONS)))
    if not isinstance(frames, int) or isinstance(frames, bool) or frames <= 0:
        raise LatrefError("--frames must be a positive number of frames, got %r" % (frames,))
    try:
        ratio = float(ratio)
    except (TypeError, ValueError):
        raise LatrefError("--ratio must be a number in [0, 0.5), got %r" % (ratio,))
    if not 0.0 <= ratio < 0.5:
        raise LatrefError("--ratio must be in [0, 0.5) (corrupted frames must stay the minority), got %g" % ratio)
    if layout is not None and layout not in LAYOUTS:
        raise LatrefError("unknown layout %r; choose one of %s" % (layout, ", ".join(LAYOUTS)))
    if not str(out).strip():
        raise LatrefError("--out is empty; give the folder of the tub to create")
    out = os.path.abspath(str(out))
    if os.path.exists(out) and not os.path.isdir(out):
        raise LatrefError("%s exists and is not a directory" % out)
    refuse_tub_path(os.path.dirname(out), "--out's folder")     # never a tub inside a car's tub
    if os.path.isdir(out) and not _only_an_empty_sidecar(out) and os.listdir(out):
        if not os.path.exists(os.path.join(out, "manifest.json")):
            raise LatrefError("%s is not empty and holds no tub; refusing to write into it" % out)
        if not is_sim_recording(out):      # never delete a car's tub: only a recording of ours is replaced
            raise LatrefError("%s holds a tub that is not a simulator recording; refusing to replace it "
                              "(--overwrite only replaces `latref sim record` / `latref demo` tubs)" % out)
        foreign = sorted(name for name in os.listdir(out) if not _is_recording_entry(name))
        if foreign:
            raise LatrefError("%s holds files a recording does not write (%s); refusing to replace it - move them "
                              "away first" % (out, ", ".join(foreign[:5]) + (" ..." if len(foreign) > 5 else "")))
        if not overwrite:
            raise LatrefError("%s already holds a tub; pass --overwrite to replace it" % out)
    parent = nearest_existing(out)
    if not os.path.isdir(parent):
        raise LatrefError("cannot write to %s (%s is not a directory)" % (out, parent))
    if not is_writable(parent) or not os.access(parent, os.X_OK):
        raise LatrefError("cannot write to %s (%s is read-only)" % (out, parent))
    return out, ratio


def is_sim_recording(out):
    """Whether the tub at ``out`` was recorded by this simulator (its manifest metadata says so,
    from the moment the recording starts): the only kind of tub --overwrite may replace."""
    try:
        with open(os.path.join(out, "manifest.json")) as f:
            lines = [ln for ln in f.read().split("\n") if ln.strip()]
        metadata = json.loads(lines[2])
    except (OSError, ValueError, IndexError):
        return False
    return isinstance(metadata, dict) and metadata.get("source") == "donkey-latref-sim"


def _is_recording_entry(name):
    """What a recording (and latref's scoring of it) writes in its folder: donkeycar's manifest,
    catalogs and images/, and the latref/ sidecar. --overwrite removes these and nothing else."""
    return name in ("manifest.json", "images", FOLDER) or (name.startswith("catalog_") and (
        name.endswith(".catalog") or name.endswith(".catalog_manifest")))


#: what a recording writes in latref/ before donkeycar's Tub exists (the overhead camera's video)
EARLY_SIDECAR_FILES = (OVERHEAD_MP4, OVERHEAD_CALIBRATION_JSON)


def _only_an_empty_sidecar(out):
    """A recording cut off before its first record leaves latref/ with nothing, or only the overhead
    camera's files, in it: the folder is still empty."""
    sidecar = os.path.join(out, FOLDER)
    return os.listdir(out) == [FOLDER] and os.path.isdir(sidecar) and \
        all(name in EARLY_SIDECAR_FILES for name in os.listdir(sidecar))


def _prepare(out, overwrite):
    if os.path.isdir(out) and os.path.exists(os.path.join(out, "manifest.json")) and overwrite \
            and is_sim_recording(out):
        for name in os.listdir(out):                # check_args refused anything else in the folder
            if _is_recording_entry(name):
                path = os.path.join(out, name)
                if os.path.isdir(path) and not os.path.islink(path):
                    shutil.rmtree(path)
                else:
                    os.remove(path)
    try:
        os.makedirs(os.path.join(out, FOLDER), exist_ok=True)
    except OSError as exc:
        raise LatrefError("cannot write to %s: %s" % (out, exc.strerror or exc))


def _open_tub(out, metadata):
    with contextlib.redirect_stdout(io.StringIO()):   # donkeycar prints a banner on import
        from donkeycar.parts.tub_v2 import Tub
    return Tub(out, inputs=TUB_INPUTS, types=TUB_TYPES, metadata=metadata)


class _Labeller(object):
    """Truth labels, as behaviour cloning sees the frames: a wall hit's veer towards the wall,
    push and reverse carry actions a pilot must not learn (label 1, kind collision); its
    forward recovery to the line is a good demonstration of getting back from the edge (label
    0, kind clean). ``phase`` keeps the crash phase (else the kind), so either reading can be
    taken (`bench drive`'s oracle without the recovery)."""

    def __init__(self):
        self.rows = []
        self.crash_frames = []      # labelled length of each finished crash
        self._bad = None

    def add(self, index, kind, cte, phase=None):
        if phase is None:
            if self._bad is not None:
                self.crash_frames.append(self._bad)
                self._bad = None
            self.rows.append([index, int(kind != "clean"), kind, cte, kind])
            return
        self._bad = (self._bad or 0) + int(phase in Crash.BAD_PHASES)
        bad = phase in Crash.BAD_PHASES
        self.rows.append([index, int(bad), "collision" if bad else "clean", cte, phase])

    def finish(self):
        if self._bad is not None:
            self.crash_frames.append(self._bad)
            self._bad = None
        return self.rows


def record_session(out, frames, corruption="mixed", ratio=schedule.PAPER_RATIO, seed=0, layout=None,
                   overwrite=False, overhead=False, camera=None, progress=None):
    """Drive the expert round a simulated track and record a tub with ground truth.

    Args:
        out: tub directory to create.
        frames: number of records (20 per second of driving).
        corruption: "none", "collision", "plastic", "raindrop", "frozen", "lag" or "mixed" (the
            paper's three). ``frozen``: the image stops updating while the expert drives on;
            ``lag``: the steering reaches the car 0.3-1 s late (``LAG_FRAMES``).
        ratio: corrupted share of the frames, in [0, 0.5) (paper: 1/11, i.e. 10:1).
        seed: everything (room, track, driver, corruptions) follows from it.
        layout: track layout (default: one of bean/wiggle/hairpin/oval by seed).
        overwrite: replace a tub already at ``out``.
        overhead: also write ``latref/overhead.mp4`` + ``latref/overhead_calibration.json``.
        camera: a CameraSpec (default 160x120 wide-angle).
        progress: callable(done, total) called every 500 frames.

    Returns:
        The truth table: a pandas DataFrame with columns ``_index, label, kind, cte, phase``.
    """
    out, ratio = check_args(out, frames, corruption, ratio, layout, overwrite)
    from donkey_latref.evaluation.corruptions import random_lens
    layout = layout or DEFAULT_LAYOUTS[int(seed) % len(DEFAULT_LAYOUTS)]
    stretches = schedule.plan(frames, corruption, ratio, seed)
    _prepare(out, overwrite)
    sim = Simulator(layout=layout, seed=seed, camera=camera)
    driver = ExpertDriver(seed=seed)
    start = int(sim.track.length * (seed % 7) / 7.0)
    sim.reset(s=start)
    cam = None
    if overhead:
        from donkey_latref.evaluation.sim.overhead import OverheadCamera
        cam = OverheadCamera(sim.world, seed=seed)
        cam.open(os.path.join(out, FOLDER, OVERHEAD_MP4))
        cam.save_calibration(os.path.join(out, FOLDER, OVERHEAD_CALIBRATION_JSON))
    tub = _open_tub(out, ["source:donkey-latref-sim", "layout:%s" % layout, "seed:%d" % int(seed),
                          "corruption:%s" % corruption])
    labels = _Labeller()
    by_start = {st.start: st for st in stretches}
    active, effect, effect_t, delay, crashes = None, None, 0, 0, []
    t0 = time.time()
    with record_clock() as clock:                   # the session's own 20 Hz clock stamps its records
        try:
            for i in range(frames):
                st = by_start.get(i - delay)
                if st is not None and active is None and not driver.crashing:
                    active, effect, effect_t = st, None, 0
                    if st.kind == "collision":
                        # a crash's length is emergent: aim the next one at what the last ones missed
                        owed = sum(s.length for s in crashes) - sum(labels.crash_frames)
                        lo, hi = schedule.LENGTHS["collision"]
                        driver.start_crash(target_frames=min(max(st.length + owed, lo), hi))
                        crashes.append(st)
                    elif st.kind == "frozen":
                        effect = _Frozen(sim.frame)
                    elif st.kind == "lag":
                        driver.start_lag(int(np.random.default_rng([st.seed, 11]).integers(LAG_FRAMES[0],
                                                                                           LAG_FRAMES[1] + 1)))
                    else:
                        effect = random_lens(st.kind, st.seed)
                elif st is not None:            # a crash ran long: push the later stretch back
                    delay += 1
                frame = sim.frame
                angle, throttle = driver.act(sim.car)
                kind = "clean"
                if active is not None and active.kind != "collision":
                    if effect is not None:
                        frame = effect.apply(frame, effect_t)
                    effect_t += 1
                    kind = active.kind
                crashing = driver.crashing and active is not None and active.kind == "collision"
                clock(t0 * 1e3 + i * FRAME_MS)
                tub.write_record({"cam/image_array": frame, "user/angle": angle, "user/throttle": throttle,
                                  "user/mode": "user"})
                labels.add(i, kind, sim.cte, driver.crash.phase if crashing else None)
                if cam is not None:
                    cam.write(sim.pose, sim.car.spec)
                sim.step(angle, throttle)
                if active is not None:
                    if active.kind == "collision":
                        if not driver.crashing:
                            active = None
                    elif effect_t >= active.length:
                        active, effect = None, None
                        driver.stop_lag()
                if progress is not None and (i + 1) % 500 == 0:
                    progress(i + 1, frames)
        finally:
            tub.close()
            if cam is not None:
                cam.close()
    rows = labels.finish()
    _write_truth(os.path.join(out, FOLDER, TRUTH_CSV), rows)
    n_bad = sum(r[1] for r in rows)
    info = {"simulator": "donkey-latref", "frames": frames, "corruption": corruption, "ratio": ratio,
            "corrupted_frames": n_bad, "actual_ratio": n_bad / float(frames), "seed": int(seed),
            "layout": layout, "track_length_m": sim.track.length, "look": sim.world.look.to_dict(),
            "camera": sim.camera.spec.to_dict(), "car": sim.car.spec.to_dict(), "hz": 20,
            "stretches": [s.to_dict() for s in stretches], "seconds": round(time.time() - t0, 2)}
    with open(os.path.join(out, FOLDER, SESSION_JSON), "w") as fh:
        json.dump(info, fh, indent=1)
    import pandas as pd
    return pd.DataFrame(rows, columns=TRUTH_COLUMNS)


class _Frozen(object):
    """A camera that stopped updating: every frame of the stretch is the one it froze on."""

    def __init__(self, frame):
        self.frame = frame.copy()

    def apply(self, frame, t):
        return self.frame


def _write_truth(path, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRUTH_COLUMNS)
        for idx, label, kind, cte, phase in rows:
            w.writerow([idx, label, kind, "%.5f" % cte, phase])


def read_truth(tub_path):
    """The truth table of a simulated tub (pandas DataFrame ``_index, label, kind, cte, phase``;
    a recording made before the phase column gets phase = kind)."""
    import pandas as pd
    path = os.path.join(str(tub_path), FOLDER, TRUTH_CSV)
    if not os.path.exists(path):
        raise LatrefError("%s has no latref/truth.csv: it was not recorded by the simulator" % tub_path)
    table = pd.read_csv(path)
    if "phase" not in table.columns:
        table["phase"] = table["kind"]
    return table
