"""Record times for tubs written here (a copied slice, a simulated session), as a car would stamp them.

donkeycar's ``Tub.write_record`` stamps ``_timestamp_ms`` from the wall clock, so a tub written
faster than real time reads as recorded at hundreds of frames a second. latref reads a tub's
recording rate from those stamps (``offline.frame_rate``), so a copy carries its source's times and
a simulated session its own 20 Hz clock.
"""
import contextlib
import io
import threading
import types

FRAME_MS = 50.0     # donkeycar's default DRIVE_LOOP_HZ of 20
_LOCK = threading.RLock()   # the stamp is donkeycar's module-level clock: one block at a time


@contextlib.contextmanager
def record_clock():
    """Within the block, ``Tub.write_record`` stamps the time set by ``clock(ms)`` (the value
    yielded), not the wall clock's; outside it nothing changes. donkeycar's clock is module-wide:
    a tub another thread writes meanwhile gets these times too (only latref's writers use this)."""
    with contextlib.redirect_stdout(io.StringIO()):     # donkeycar prints a banner on import
        from donkeycar.parts import tub_v2
    now = [0.0]

    def clock(ms):
        now[0] = float(ms)
    with _LOCK:
        real = tub_v2.time
        tub_v2.time = types.SimpleNamespace(time=lambda: now[0] / 1000.0)
        try:
            yield clock
        finally:
            tub_v2.time = real
