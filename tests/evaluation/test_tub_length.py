"""benchmarks/tub_length.py: each piece of a real tub decided on its own, judged against the labels."""
import numpy as np

from shared_tubs import load_script

from donkey_latref.events import Event


def test_pieces_are_decided_alone_and_judged_against_the_labels(office_300, tmp_path):
    tub_length = load_script("benchmarks/tub_length.py")
    from donkey_latref.offline.thresholds import DecisionConfig
    cfg = DecisionConfig()
    z, _ = tub_length.signals_of(office_300, tmp_path, 60, 0)          # 300 real frames, a short fit
    z["pcc"] = np.where(np.isfinite(z["pcc"]), 0.9, np.nan)             # a 60-step CAE's PCC is not the question
    n = len(z["indexes"])
    whole = tub_length.piece_metrics(z, [], n, cfg)
    assert whole[2] == n and whole[0] == 0                              # clean driving: no false event
    blurred = dict(z)
    blurred["raw_sharpness"] = z["raw_sharpness"].copy()
    blurred["raw_sharpness"][190:240] -= 3.0                            # the view's detail gone for 2.5 s
    pieces = tub_length.piece_metrics(blurred, [], 150, cfg)
    assert pieces[0] == 1 and pieces[2] == 300                          # one false event, in the second piece
    assert tub_length.piece_metrics(blurred, [], 200, cfg)[[0, 2]].tolist() == [1, 200]   # the last 100 left out
    assert tub_length.piece_metrics(blurred, [], 100, cfg)[[0, 2]].tolist() == [2, 300]   # cut in two by pieces of 100
    first = tub_length.piece_metrics({k: v[:150] for k, v in blurred.items()}, [], 150, cfg)
    assert first[0] == 0                                                # the first piece never sees it
    first_index, last_index = int(z["indexes"][185]), int(z["indexes"][245])
    labelled = [Event(first_index, last_index, "crash", "label", "")]
    counted = tub_length.piece_metrics(blurred, labelled, 150, cfg)
    assert counted[0] == 0 and counted[3:].tolist() == [1, 1]           # labelled: caught, no false event
    assert np.all(counted[2] < pieces[2])                               # the event's frames are not clean
