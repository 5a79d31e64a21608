"""Tubs written here carry real record times: a copy its source's, a simulated session 20 Hz."""
import time

import numpy as np
import pytest

from shared_tubs import OFFICE, import_donkeycar_tub, needs_shared


def _times(path):
    from donkey_latref.offline.tubs import open_tub
    return open_tub(path).times


@needs_shared
def test_a_copy_keeps_its_sources_record_times(office_300):
    from donkey_latref.offline.tubs import open_tub
    source = open_tub(OFFICE)
    live = np.flatnonzero(source.live)[2000:2300]          # office_300 is these records
    assert np.array_equal(_times(office_300), source.times[live])
    assert 45 <= np.median(np.diff(_times(office_300))) <= 55       # office was driven at 20 Hz


def test_a_simulated_session_is_stamped_at_20_hz(tmp_path):
    from donkey_latref.evaluation.sim.recorder import record_session
    record_session(tmp_path / "sim", 60, "none", seed=1)
    assert np.all(np.diff(_times(tmp_path / "sim")) == 50)


def test_outside_the_block_donkeycar_stamps_the_wall_clock_again(tmp_path):
    from donkey_latref.evaluation.record_clock import record_clock
    Tub = import_donkeycar_tub()
    tub = Tub(str(tmp_path / "t"), inputs=["user/angle"], types=["float"])
    try:
        with pytest.raises(RuntimeError):
            with record_clock() as clock:
                clock(1000.0)
                tub.write_record({"user/angle": 0.0})
                raise RuntimeError("a copy failing half-way")
        before = time.time() * 1000
        tub.write_record({"user/angle": 0.0})
    finally:
        tub.close()
    stamps = _times(tmp_path / "t")
    assert stamps[0] == 1000.0 and stamps[1] >= before - 1
