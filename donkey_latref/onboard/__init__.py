"""On the car: numpy, opencv, onnxruntime (and donkeycar) only; Python 3.6-safe.

    runner.py        OnnxRunner: opens a latref .onnx, picks providers, checks contract and camera
    detector.py      AnomalyDetector part: cam/image_array -> latref/pcc, latref/anomaly[, latref/rule]
    pilot.py         OnnxPilot part: cam/image_array -> pilot/angle, pilot/throttle
    guard.py         AnomalyGuard part: caps or stops the autopilot's throttle while the view is anomalous
    train_filter.py  latref_train_filter(): the TRAIN_FILTER hook for `donkey train`
    pcc.py           the PCC in numpy (reference for the exported graph)

This package never loads torch: a test imports it with torch blocked. Modules are not
imported here, so `import donkey_latref.onboard` does not load onnxruntime.
"""
