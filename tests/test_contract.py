import json

import cv2
import numpy as np
import pytest

from donkey_latref.contract import CONTRACT_VERSION, AreaResize, ContractError, FrameContract
from shared_tubs import CUPS, OFFICE, VINYL, needs_shared
from donkey_latref.onboard.pcc import pcc


def test_preprocess_resizes_scales_and_lays_out_nchw():
    c = FrameContract(64, 64)
    frame = np.zeros((120, 160, 3), np.uint8)
    frame[..., 0] = 255  # pure red stays in channel 0 (RGB, no BGR swap)
    x = c.preprocess(frame)
    assert x.shape == (1, 3, 64, 64) and x.dtype == np.float32
    assert np.allclose(x[0, 0], 1.0) and np.allclose(x[0, 1:], 0.0)


def test_contract_roundtrips_and_refuses_newer_versions():
    c = FrameContract(96, 64)
    assert FrameContract.from_json(c.to_json()) == c
    newer = dict(c.to_dict(), version=CONTRACT_VERSION + 1)
    with pytest.raises(ContractError, match="upgrade"):
        FrameContract.from_dict(newer)
    with pytest.raises(ContractError, match="channel order"):
        FrameContract.from_dict(dict(c.to_dict(), channel_order="BGR"))
    with pytest.raises(ContractError):
        FrameContract.from_json("{not json")


@pytest.mark.parametrize("version, read", [(1, 1), ("1", 1), (1.0, 1), (" 1 ", 1), (2, "upgrade"), ("2.0", "upgrade"),
                                           (10 ** 400, "upgrade"), (float("inf"), "upgrade"), (True, "not a whole"),
                                           (0, "not a whole"), ("1.5", "not a whole"), (None, "not a whole"),
                                           (float("nan"), "not a whole"), ("v1", "not a whole")])
def test_a_contract_version_is_a_whole_number_and_a_newer_one_says_upgrade(version, read):
    from donkey_latref.contract import checked_version
    if isinstance(read, int):
        assert checked_version(version) == read
    else:
        with pytest.raises(ContractError, match=read):
            checked_version(version)


@pytest.mark.parametrize("scale", [float("nan"), 1 / 127.5, True, "1/255"])
def test_a_contract_scaling_pixels_otherwise_is_refused(scale):
    d = dict(FrameContract().to_dict(), scale=scale)
    with pytest.raises(ContractError, match="scaled by"):
        FrameContract.from_dict(d)


@pytest.mark.parametrize("bad", [None, np.zeros((120, 160), np.uint8), np.zeros((120, 160, 3), np.float32), [1, 2]])
def test_bad_frames_are_refused_by_name(bad):
    with pytest.raises(ContractError):
        FrameContract().preprocess(bad)


def test_pcc_matches_numpy_corrcoef_and_handles_constant_frames():
    rng = np.random.RandomState(0)
    a, b = rng.rand(4, 3, 8, 8), rng.rand(4, 3, 8, 8)
    b[1] = a[1] * 2 + 1  # perfectly correlated
    got = pcc(a, b)
    want = [np.corrcoef(a[i].ravel(), b[i].ravel())[0, 1] for i in range(4)]
    assert np.allclose(got, want, atol=1e-6)
    assert got[1] == pytest.approx(1.0, abs=1e-6)
    assert pcc(np.ones((1, 3, 8, 8)), a[:1])[0] == 0.0  # a frozen grey frame is not "perfect"
    json.dumps(float(got[0]))


@needs_shared
def test_fast_area_resize_gives_cv2s_bytes_on_real_frames_of_every_shared_tub():
    c = FrameContract(64, 64)
    frames = []
    for tub in (OFFICE, VINYL, CUPS):
        paths = sorted((tub / "images").glob("*.jpg"))[::150][:40]
        frames += [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths]
    assert len(frames) >= 100
    assert AreaResize(120, 160, 64, 64).fast                    # the shared tubs' camera takes the fast path
    for f in frames:
        want = cv2.resize(f, (64, 64), interpolation=cv2.INTER_AREA)
        small, x = c.prepare(f)
        assert np.array_equal(c.resize(f), want) and np.array_equal(small, want)
        assert np.array_equal(x, c.to_tensor(want[None])) and x.flags.c_contiguous


@pytest.mark.parametrize("shape,out", [((224, 224), (64, 64)), ((240, 320), (64, 64)), ((120, 160), (48, 32)),
                                       ((121, 161), (64, 64)), ((64, 64), (64, 64)), ((128, 128), (64, 64)),
                                       ((120, 160), (80, 60)), ((96, 128), (64, 64)), ((32, 40), (64, 64))])
def test_area_resize_of_other_camera_shapes_is_cv2s_up_to_rounding_ties(shape, out):
    rng = np.random.RandomState(1)
    frame = rng.randint(0, 256, shape + (3,)).astype(np.uint8)   # noise: far more ties than a camera frame
    c = FrameContract(*out)
    want = cv2.resize(frame, out, interpolation=cv2.INTER_AREA)
    got, x = c.prepare(frame)
    diff = np.abs(got.astype(int) - want)
    assert diff.max() <= 1 and (diff > 0).mean() < 2e-3          # ties at .5 may round the other way
    resizer = AreaResize(shape[0], shape[1], out[1], out[0])
    if not resizer.fast:                                          # whole factors, growing, odd sizes: cv2 itself
        assert diff.max() == 0
    assert np.array_equal(c.resize(frame), got) and np.array_equal(x, c.to_tensor(got[None]))
