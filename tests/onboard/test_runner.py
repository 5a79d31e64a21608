"""Start-up checks of the ONNX runner: every bad model or camera is refused with one clear line."""
import json

import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.model_card import parse_size
from donkey_latref.onboard.runner import DEFAULT_PROVIDERS, OnboardModelError, OnnxRunner, choose_providers


def _rewrite(src, dst, **meta):
    """A copy of ``src`` with some metadata values replaced (None removes the key)."""
    onnx = pytest.importorskip("onnx")
    model = onnx.load(str(src))
    props = {p.key: p.value for p in model.metadata_props}
    for k, v in meta.items():
        key = "latref." + k
        if v is None:
            props.pop(key, None)
        else:
            props[key] = v
    del model.metadata_props[:]
    for k, v in props.items():
        e = model.metadata_props.add()
        e.key, e.value = k, v
    onnx.save(model, str(dst))
    return dst


def _contract(**changes):
    d = {"channel_order": "RGB", "channels": 3, "height": 64, "interpolation": "INTER_AREA", "layout": "NCHW",
         "scale": 1 / 255.0, "version": 1, "width": 64}
    d.update(changes)
    return json.dumps(d, sort_keys=True)


def test_good_model_reads_everything_from_the_file(detector_onnx):
    r = OnnxRunner(detector_onnx, kind="detector", threads=1, camera_size=(160, 120, 3))
    assert r.input_name == "image" and r.input_shape == (1, 3, 64, 64)
    assert r.output_names == ["reconstruction", "pcc"]
    assert r.providers[0] == "CPUExecutionProvider" and r.threads == 1
    assert r.warmup_ms is not None and r.source_size == (160, 120)


def test_missing_file(tmp_path):
    with pytest.raises(OnboardModelError, match="does not exist"):
        OnnxRunner(tmp_path / "nope.onnx")
    with pytest.raises(OnboardModelError, match="no model file"):
        OnnxRunner("")


@pytest.mark.parametrize("content", [b"this is a text file, not a model\n", b"", bytes(range(256)) * 4])
def test_not_onnx(tmp_path, content):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(content)
    with pytest.raises(OnboardModelError, match="not an ONNX model|cannot load"):
        OnnxRunner(bad)


def test_errors_are_latref_errors():
    assert issubclass(OnboardModelError, LatrefError)


def test_newer_contract_version(detector_onnx, tmp_path):
    path = _rewrite(detector_onnx, tmp_path / "v2.onnx", contract=_contract(version=2), contract_version="2")
    with pytest.raises(OnboardModelError, match="frame contract v2 but this donkey-latref knows up to v1; upgrade"):
        OnnxRunner(path)


@pytest.mark.parametrize("contract, declared", [
    (_contract(version=2), None),                               # the contract alone says v2
    (_contract(), "2"),                                         # the metadata alone says v2
    (_contract(version="2.0"), "2"),                            # written as a float
    (json.dumps({"version": 2, "w": 64, "h": 64}), "2"),        # a v2 that renamed its fields
    (_contract(version=2, channel_order="BGR"), "2"),           # ... or changed what v1 fixes
])
def test_a_newer_contract_says_upgrade_whatever_else_it_changed(detector_onnx, tmp_path, contract, declared):
    path = _rewrite(detector_onnx, tmp_path / "v2.onnx", contract=contract, contract_version=declared)
    with pytest.raises(OnboardModelError, match="frame contract v2 but this donkey-latref knows up to v1; upgrade"):
        OnnxRunner(path)


def test_contract_versions_that_are_not_whole_numbers_are_refused(detector_onnx, tmp_path):
    path = _rewrite(detector_onnx, tmp_path / "x.onnx", contract=_contract(version=0), contract_version="1")
    with pytest.raises(OnboardModelError, match="version 0 is not a whole number"):
        OnnxRunner(path)
    path = _rewrite(detector_onnx, tmp_path / "y.onnx", contract_version="1.5")
    with pytest.raises(OnboardModelError, match="version '1.5' is not a whole number"):
        OnnxRunner(path)


@pytest.mark.parametrize("change, message", [
    ({"scale": 1 / 127.5}, "scaled by 0.00784"),
    ({"scale": "1/255"}, "scaled by '1/255'"),
    ({"layout": "NHWC"}, "layout 'NHWC'"),
    ({"interpolation": "INTER_LINEAR"}, "interpolation 'INTER_LINEAR'"),
])
def test_a_contract_feeding_other_pixels_is_refused(detector_onnx, tmp_path, change, message):
    path = _rewrite(detector_onnx, tmp_path / "x.onnx", contract=_contract(**change))
    with pytest.raises(OnboardModelError, match=message):
        OnnxRunner(path)


def test_a_contract_that_is_not_an_object_is_unreadable(detector_onnx, tmp_path):
    path = _rewrite(detector_onnx, tmp_path / "x.onnx", contract="[1, 2]")
    with pytest.raises(OnboardModelError, match="unreadable frame contract: not a JSON object"):
        OnnxRunner(path)


def test_no_contract(detector_onnx, tmp_path):
    path = _rewrite(detector_onnx, tmp_path / "x.onnx", contract=None)
    with pytest.raises(OnboardModelError, match="carries no frame contract"):
        OnnxRunner(path)


def test_graph_input_does_not_match_its_contract(detector_onnx, tmp_path):
    path = _rewrite(detector_onnx, tmp_path / "x.onnx", contract=_contract(width=32, height=32))
    with pytest.raises(OnboardModelError, match="contract says Nx3x32x32"):
        OnnxRunner(path)


def test_a_grey_camera_is_refused_at_start_by_a_model_of_rgb_tubs(detector_onnx):
    with pytest.raises(OnboardModelError, match=r"grey \(1-channel\) frames; detector.onnx was fitted on an RGB "
                                                r"camera's tubs: set IMAGE_DEPTH = 3"):
        OnnxRunner(detector_onnx, camera_size=(160, 120, 1))
    with pytest.raises(OnboardModelError, match="4-channel frames; latref takes RGB"):
        OnnxRunner(detector_onnx, camera_size=(160, 120, 4))


def test_camera_of_another_aspect_is_refused(detector_onnx):
    with pytest.raises(OnboardModelError, match="trained on 160x120 camera frames but this camera gives 224x224"):
        OnnxRunner(detector_onnx, camera_size=(224, 224, 3))
    OnnxRunner(detector_onnx, camera_size=(320, 240, 3))  # same aspect: fine (warning only)


def test_camera_smaller_than_the_model_input(detector_onnx, tmp_path):
    path = _rewrite(detector_onnx, tmp_path / "x.onnx", source_size=None)
    with pytest.raises(OnboardModelError, match="smaller than the model input"):
        OnnxRunner(path, camera_size=(48, 36, 3))


def test_wrong_kind(detector_onnx, tmp_path):
    with pytest.raises(OnboardModelError, match="is a latref detector model, not a pilot model"):
        OnnxRunner(detector_onnx, kind="pilot")
    path = _rewrite(detector_onnx, tmp_path / "x.onnx", kind=None)
    with pytest.raises(OnboardModelError, match="no latref metadata"):
        OnnxRunner(path, kind="detector")


def test_provider_choice():
    assert choose_providers(None, ["CPUExecutionProvider"]) == ["CPUExecutionProvider"]
    assert choose_providers(None, ["CPUExecutionProvider", "CUDAExecutionProvider", "TensorrtExecutionProvider"]) \
        == list(DEFAULT_PROVIDERS)
    assert choose_providers(["CUDAExecutionProvider", "CPUExecutionProvider"],
                            ["CPUExecutionProvider", "CUDAExecutionProvider"]) == ["CUDAExecutionProvider",
                                                                                   "CPUExecutionProvider"]
    with pytest.raises(OnboardModelError, match="none of the execution providers"):
        choose_providers(["CUDAExecutionProvider"], ["CPUExecutionProvider"])


def test_providers_given_as_name_and_options_pairs(detector_onnx, monkeypatch):
    """onnxruntime's own (name, {options}) form: filtered by name, its options reach the session,
    and the car's TensorRT cache options stay unless the config sets its own."""
    from donkey_latref.onboard.runner import _provider_entry, provider_fallbacks
    cpu = ("CPUExecutionProvider", {"arena_extend_strategy": "kSameAsRequested"})
    cuda = ("CUDAExecutionProvider", {"device_id": 0})
    assert choose_providers([cuda, cpu], ["CPUExecutionProvider"]) == [cpu]
    assert choose_providers(cpu, ["CPUExecutionProvider"]) == [cpu]          # one pair, not in a list
    trt = ("TensorrtExecutionProvider", {"trt_fp16_enable": True, "trt_engine_cache_path": "/data/trt"})
    name, options = _provider_entry(trt, "/models/detector.onnx")
    assert name == trt[0] and options["trt_fp16_enable"] and options["trt_engine_cache_enable"]
    assert options["trt_engine_cache_path"] == "/data/trt"                  # the config's own wins
    assert provider_fallbacks([trt, cuda, cpu]) == [[trt, cuda, cpu], [cuda, cpu], [cpu]]
    import onnxruntime
    real, seen = onnxruntime.InferenceSession, []

    def session(path, options=None, providers=None, **kwargs):      # the real session, its providers noted
        seen.append(providers)
        return real(path, options, providers=providers, **kwargs)
    monkeypatch.setattr(onnxruntime, "InferenceSession", session)
    r = OnnxRunner(detector_onnx, providers=[cuda, cpu])
    assert r.providers == ["CPUExecutionProvider"] and seen == [[cpu]]
    assert r.run(np.zeros((1, 3, 64, 64), np.float32), ["pcc"])[0].shape == (1,)
    with pytest.raises(OnboardModelError, match="neither a name nor a"):
        OnnxRunner(detector_onnx, providers=[("CPUExecutionProvider",)])
    with pytest.raises(OnboardModelError, match="neither a name nor a"):
        choose_providers([42], ["CPUExecutionProvider"])
    # the same pairs as lists (JSON, a hand-written config), as {name: options}, and a value that is no list
    assert choose_providers([list(cuda), list(cpu)], ["CPUExecutionProvider"]) == [cpu]
    assert choose_providers(list(cpu), ["CPUExecutionProvider"]) == [cpu]
    assert choose_providers(dict([cuda, cpu]), ["CUDAExecutionProvider", "CPUExecutionProvider"]) == [cuda, cpu]
    with pytest.raises(OnboardModelError, match="must be a list of names"):
        OnnxRunner(detector_onnx, providers=1)


def test_onnxruntimes_own_fallback_does_not_drop_the_configured_options(detector_onnx, monkeypatch, caplog):
    """onnxruntime 1.10 retries a failing TensorRT session inside InferenceSession on its bare CUDA/CPU
    list; the runner sees it opened without TensorRT and goes on down its own list, options kept."""
    import logging
    import onnxruntime
    real, seen = onnxruntime.InferenceSession, []
    trt = ("TensorrtExecutionProvider", {"trt_fp16_enable": True})
    cuda = ("CUDAExecutionProvider", {"device_id": 0, "gpu_mem_limit": 1 << 29})

    def session(path, options=None, providers=None, **kwargs):
        seen.append(providers)
        return real(path, options, providers=["CPUExecutionProvider"])   # as after its own silent fallback
    monkeypatch.setattr(onnxruntime, "get_available_providers",
                        lambda: ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"])
    monkeypatch.setattr(onnxruntime, "InferenceSession", session)
    with caplog.at_level(logging.WARNING):
        r = OnnxRunner(detector_onnx, providers=[trt, cuda, "CPUExecutionProvider"])
    assert [p[0][0] if isinstance(p[0], tuple) else p[0] for p in seen] == [
        "TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
    assert seen[1][0] == cuda                                   # CUDA was tried with its own options
    assert r.providers == ["CPUExecutionProvider"]
    assert any("did not open on TensorrtExecutionProvider" in rec.message for rec in caplog.records)


def test_configured_provider_missing_is_a_start_up_error(detector_onnx):
    with pytest.raises(OnboardModelError, match="none of the execution providers"):
        OnnxRunner(detector_onnx, providers=["NoSuchExecutionProvider"])


def test_threads_are_configurable(detector_onnx):
    r = OnnxRunner(detector_onnx, threads=2, warmup=False)
    assert r.threads == 2 and r.warmup_ms is None
    out = r.run(np.zeros((1, 3, 64, 64), np.float32), ["pcc"])
    assert out[0].shape == (1,)


def test_parse_size():
    assert parse_size("160x120") == (160, 120)
    assert parse_size("") is None and parse_size(None) is None


def test_a_gpu_provider_that_fails_falls_back_to_cpu(detector_onnx, monkeypatch, caplog):
    import logging
    import onnxruntime
    real = onnxruntime.InferenceSession
    seen = []

    def session(path, options=None, providers=None, **kwargs):
        seen.append(providers)
        names = [p[0] if isinstance(p, tuple) else p for p in providers]
        if "TensorrtExecutionProvider" in names:
            raise RuntimeError("libnvinfer.so.8: cannot open shared object file")
        return real(path, options, providers=providers)
    monkeypatch.setattr(onnxruntime, "get_available_providers",
                        lambda: ["TensorrtExecutionProvider", "CPUExecutionProvider"])
    monkeypatch.setattr(onnxruntime, "InferenceSession", session)
    with caplog.at_level(logging.WARNING):
        r = OnnxRunner(detector_onnx)
    assert r.providers == ["CPUExecutionProvider"]
    trt = seen[0][0]
    assert trt[0] == "TensorrtExecutionProvider" and trt[1]["trt_engine_cache_enable"]
    assert trt[1]["trt_engine_cache_path"].endswith("trt_cache")
    assert any("retrying on ['CPUExecutionProvider']" in rec.message for rec in caplog.records)


def test_tensorrt_failing_goes_on_to_cuda_and_a_failed_warm_up_down_the_list(detector_onnx, monkeypatch, caplog):
    """On a Jetson: TensorRT cannot build (read-only trt_cache, its workspace), so CUDA is next, not the
    CPU at once; CUDA opens but its warm-up runs out of memory, so the CPU - and the car starts."""
    import logging
    import onnxruntime
    from donkey_latref.onboard.runner import provider_fallbacks
    trt, cuda, cpu = "TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"
    assert provider_fallbacks([trt, cuda, cpu]) == [[trt, cuda, cpu], [cuda, cpu], [cpu]]
    assert provider_fallbacks([trt, cuda]) == [[trt, cuda], [cuda]]           # the CPU was not asked for
    assert provider_fallbacks([cpu]) == [[cpu]]
    real, seen = onnxruntime.InferenceSession, []

    class OnCuda(object):                     # a session that opened on CUDA and fails when it runs
        def __init__(self, inner):
            self.inner = inner

        def get_providers(self):
            return [cuda, cpu]

        def run(self, *args, **kwargs):
            raise RuntimeError("CUDA failure 2: out of memory")

        def __getattr__(self, name):
            return getattr(self.inner, name)

    def session(path, options=None, providers=None, **kwargs):
        names = [p[0] if isinstance(p, tuple) else p for p in providers]
        seen.append(names)
        if trt in names:
            raise RuntimeError("TensorRT EP could not create trt_cache: Read-only file system")
        inner = real(path, options, providers=[cpu])
        return OnCuda(inner) if cuda in names else inner
    monkeypatch.setattr(onnxruntime, "get_available_providers", lambda: [trt, cuda, cpu])
    monkeypatch.setattr(onnxruntime, "InferenceSession", session)
    with caplog.at_level(logging.WARNING):
        r = OnnxRunner(detector_onnx)
    assert seen == [[trt, cuda, cpu], [cuda, cpu], [cpu]] and r.providers == [cpu] and r.warmup_ms is not None
    assert any("failed its warm-up" in rec.message for rec in caplog.records)
    seen.clear()
    with pytest.raises(OnboardModelError, match="fails its warm-up inference"):
        OnnxRunner(detector_onnx, providers=[trt, cuda])                       # nothing left to go down to


def test_an_int8_file_on_a_gpu_provider_says_to_export_float32(detector_onnx, tmp_path, monkeypatch, caplog):
    """The int8 default is for a CPU: where the session runs on CUDA, the owner is told at start-up
    which export keeps the model on the GPU; a float32 file on CUDA, or int8 on the CPU, says nothing."""
    import logging
    import onnxruntime
    int8 = _rewrite(detector_onnx, tmp_path / "int8.onnx", weights="int8")
    real = onnxruntime.InferenceSession

    class OnCuda(object):                 # the real session, reporting the providers a Jetson's would
        def __init__(self, path, options=None, providers=None, **kwargs):
            self._s = real(path, options, providers=["CPUExecutionProvider"])

        def get_providers(self):
            return ["CUDAExecutionProvider", "CPUExecutionProvider"]

        def __getattr__(self, name):
            return getattr(self._s, name)
    monkeypatch.setattr(onnxruntime, "get_available_providers", lambda: ["CUDAExecutionProvider", "CPUExecutionProvider"])
    monkeypatch.setattr(onnxruntime, "InferenceSession", OnCuda)

    def warned(path, providers=None):
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            r = OnnxRunner(path, providers=providers)
        return r, [rec.message for rec in caplog.records if "--weights float32" in rec.message]
    r, lines = warned(int8)
    assert r.weights == "int8" and r.providers[0] == "CUDAExecutionProvider" and len(lines) == 1
    assert "int8 weights" in lines[0] and str(int8) in lines[0]
    assert warned(detector_onnx)[1] == []                                   # float32 on the GPU
    monkeypatch.setattr(onnxruntime, "InferenceSession", real)
    assert warned(int8, providers=["CPUExecutionProvider"])[1] == []        # int8 on the CPU: what it is for


def test_provider_names_and_model_paths_as_a_car_owner_writes_them(detector_onnx, tmp_path, caplog):
    """LATREF_PROVIDERS as one string; a typo in a provider name; a model path that is a folder."""
    import logging
    assert OnnxRunner(detector_onnx, providers="CPUExecutionProvider").providers == ["CPUExecutionProvider"]
    assert OnnxRunner(detector_onnx, providers="CUDAExecutionProvider, CPUExecutionProvider").providers == \
        ["CPUExecutionProvider"]
    with caplog.at_level(logging.WARNING):
        r = OnnxRunner(detector_onnx, providers=["CUDAExecutionProvder", "CPUExecutionProvider"])
    assert r.providers == ["CPUExecutionProvider"]
    assert any("'CUDAExecutionProvder' is not an onnxruntime execution provider name" in rec.getMessage()
               for rec in caplog.records)
    with pytest.raises(OnboardModelError, match="is a folder; give the .onnx file"):
        OnnxRunner(tmp_path)
