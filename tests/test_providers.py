"""The provider table and the one session factory: what every session of the toolkit is made by."""

import json
import shutil

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from recsm_export.runtime import providers
from recsm_export.runtime.providers import ProviderUnavailableError, SessionSettings
from recsm_export.runtime.sessions import create_session
from recsm_export.runtime.runner import StreamRunner

from .test_runtime import run_in_subprocess

OPENVINO = "OpenVINOExecutionProvider"
openvino_status = providers.status(OPENVINO)
needs_openvino = pytest.mark.skipif(not openvino_status.available, reason=f"OpenVINO: {openvino_status.reason}")


@pytest.fixture(scope="module")
def conv_model(tmp_path_factory):
    """A 3x3 convolution: enough to tell a provider's arithmetic from another's."""
    weights = np.random.default_rng(0).standard_normal((4, 3, 3, 3)).astype(np.float32)
    graph = helper.make_graph([helper.make_node("Conv", ["x", "w"], ["y"], pads=[1, 1, 1, 1])], "conv",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 32, 32])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 4, 32, 32])],
                              [numpy_helper.from_array(weights, "w")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path_factory.mktemp("providers") / "conv.onnx"
    onnx.save(model, str(path))
    return path


def run(session, seed=1):
    x = np.random.default_rng(seed).standard_normal((1, 3, 32, 32)).astype(np.float32) * 50
    return session.run(None, {"x": x})[0]


def test_the_table_knows_every_provider_by_name_and_alias():
    names = [p.name for p in providers.PROVIDERS]
    assert names[-1] == "CPUExecutionProvider" and {"CUDAExecutionProvider", "TensorrtExecutionProvider", OPENVINO} <= set(names)
    assert providers.canonical("openvino") == OPENVINO and providers.canonical("TRT") == "TensorrtExecutionProvider"
    with pytest.raises(ValueError, match="unknown execution provider 'npu'.*cpu \\(CPUExecutionProvider\\)"):
        providers.canonical("npu")


def test_the_cpu_provider_is_always_available_and_absent_ones_say_why():
    rows = {row.name: row for row in providers.table()}
    assert rows["CPUExecutionProvider"].available
    for row in rows.values():
        assert row.available or row.reason  # never absent without a reason


@pytest.mark.skipif(providers.status("cuda").available, reason="CUDA is usable here: its absence cannot be reported")
def test_cuda_absent_from_a_cpu_build_of_onnxruntime_says_so():
    assert "not offered by this onnxruntime" in providers.status("cuda").reason


def test_cpu_session_runs_and_settings_are_applied(conv_model, tmp_path):
    plain = create_session(conv_model)
    assert plain.get_providers()[0] == "CPUExecutionProvider"
    prefix = tmp_path / "trace"
    profiled = create_session(conv_model, SessionSettings(threads=1, stop_spinning=True, profile_prefix=str(prefix)))
    np.testing.assert_array_equal(run(plain), run(profiled))
    assert profiled.end_profiling().startswith(str(prefix))


def test_a_precision_the_provider_cannot_give_is_refused(conv_model):
    with pytest.raises(ValueError, match="CPUExecutionProvider cannot be asked for bf16"):
        create_session(conv_model, SessionSettings("cpu", "bf16"))


def test_an_unusable_provider_raises_with_its_reason(conv_model, monkeypatch):
    monkeypatch.setattr(providers, "status", lambda name: providers.ProviderStatus(providers.canonical(name), False, "not here"))
    with pytest.raises(ProviderUnavailableError, match="CUDAExecutionProvider: not here"):
        create_session(conv_model, SessionSettings("cuda"))


def test_a_missing_plugin_is_reported_with_the_extra_that_installs_it(monkeypatch):
    monkeypatch.setattr(providers, "_plugin_errors", {})
    real_import = providers.importlib.import_module

    def no_plugin(name):
        if name in ("onnxruntime_ep_openvino", "openvino"):  # neither ONNX Runtime's plugin nor OpenVINO's own runtime
            raise ImportError(name)
        return real_import(name)

    from recsm_export.runtime import openvino_backend

    monkeypatch.setattr(providers.importlib, "import_module", no_plugin)
    monkeypatch.setattr(openvino_backend.importlib, "import_module", no_plugin)
    monkeypatch.setattr(openvino_backend, "_runtime", {})
    row = providers.status("openvino")
    assert not row.available and "pip install 'recsm-deploy[openvino]'" in row.reason and "openvino package" in row.reason


@needs_openvino
def test_openvino_fp32_matches_the_cpu_provider_and_bf16_is_coarser(conv_model):
    reference = run(create_session(conv_model))
    exact = create_session(conv_model, SessionSettings("openvino", "fp32", threads=2))
    assert exact.get_providers()[0] == OPENVINO
    assert np.abs(run(exact) - reference).max() < 1e-3 * np.abs(reference).max()
    from recsm_export.runtime import openvino_backend

    if openvino_backend.precision_unavailable_reason("bf16"):  # no bf16 arithmetic here: refused, not run as fp32
        with pytest.raises(RuntimeError, match="no bf16 arithmetic"):
            create_session(conv_model, SessionSettings("openvino", "bf16"))
        return
    coarse = run(create_session(conv_model, SessionSettings("openvino", "bf16")))
    assert np.abs(coarse - reference).max() > np.abs(run(exact) - reference).max()


def _bundle_preferring_openvino(tiny_bundle, tmp_path):
    copy = tmp_path / "bundle"
    shutil.copytree(tiny_bundle.bundle, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["sessions"] = [{"provider": OPENVINO, "precision": "fp32", "validated": True, "step_median_ms": 1.0},
                            {"provider": "CPUExecutionProvider", "precision": "fp32", "validated": True, "step_median_ms": 2.0}]
    (copy / "manifest.json").write_text(json.dumps(manifest))
    return copy


def test_a_bundle_with_an_openvino_session_opens_without_the_plugin(tiny_bundle, tmp_path):
    copy = _bundle_preferring_openvino(tiny_bundle, tmp_path)
    result = run_in_subprocess("""
        import sys
        for name in ("torch", "recsm", "recsm_export", "onnxruntime_ep_openvino", "openvino"):
            sys.modules[name] = None  # neither OpenVINO runtime is installed here, nor the toolkit
        sys.path.insert(0, ".")
        import json, numpy as np
        from runner import StreamRunner
        runner = StreamRunner.open(".")
        frame = np.full((64, 128, 3), 90, np.uint8)
        runner.step(frame, frame)
        print(json.dumps(runner.stats.to_dict()))
    """, cwd=copy)
    assert result.returncode == 0, result.stderr
    stats = json.loads(result.stdout.strip().splitlines()[-1])
    assert stats["provider"] == "CPUExecutionProvider"
    assert "OpenVINOExecutionProvider (fp32) absent" in stats["fallback"] and "recsm-deploy[openvino]" in stats["fallback"]


@needs_openvino
def test_the_runner_takes_the_bundles_first_usable_session(tiny_bundle, tmp_path):
    copy = _bundle_preferring_openvino(tiny_bundle, tmp_path)
    runner = StreamRunner.open(copy)
    assert runner.stats.provider == OPENVINO and runner.stats.fallback == ""
    frame = np.full((64, 128, 3), 90, np.uint8)
    assert np.isfinite(runner.step(frame, frame)).all()
    assert StreamRunner.open(copy, providers=["cpu"]).stats.provider == "CPUExecutionProvider"


def test_asking_for_a_provider_the_bundle_was_not_validated_on_is_an_error(tiny_bundle):
    with pytest.raises(ValueError, match="not validated on CUDAExecutionProvider"):
        StreamRunner.open(tiny_bundle.bundle, providers=["cuda"])


def test_where_the_plugin_offers_no_device_openvinos_own_runtime_runs_the_same_graph(conv_model, monkeypatch):
    """Issue 49.2: on CPUs where onnxruntime-ep-openvino enumerates no device, OpenVINO's runtime stands in behind the
    same session interface, fp32 as exact as the CPU provider's and bf16 asked of it like the plugin would be."""
    from recsm_export.runtime import openvino_backend

    assert openvino_backend.unavailable_reason() == ""  # the openvino extra (installed by the test command) brings it
    monkeypatch.setattr(providers, "_devices", lambda provider: [])  # the plugin as on that CPU: registered, no device
    state = providers.status(OPENVINO)
    assert state.available and state.runtime == "openvino" and "OpenVINO's own runtime runs it" in state.reason
    assert providers.runtime_name(OPENVINO).startswith("openvino ")
    reference = run(create_session(conv_model))
    for precision, tolerance in (("fp32", 1e-5), ("bf16", 2e-2)):
        if precision == "bf16" and openvino_backend.precision_unavailable_reason("bf16"):
            # A CPU without bf16 arithmetic (AVX2 only): OpenVINO would compile f32 under the bf16 name; refused instead.
            with pytest.raises(RuntimeError, match="no bf16 arithmetic"):
                create_session(conv_model, SessionSettings(OPENVINO, precision, threads=1))
            continue
        session = create_session(conv_model, SessionSettings(OPENVINO, precision, threads=1))
        assert isinstance(session, openvino_backend.OpenVINOSession) and session.get_providers() == [OPENVINO]
        assert [(p.name, p.shape) for p in session.get_inputs()] == [("x", [1, 3, 32, 32])]
        assert [p.name for p in session.get_outputs()] == ["y"]
        error = np.abs(run(session) - reference).max() / np.abs(reference).max()
        assert error < tolerance, (precision, error)
        if precision == "bf16":  # asked for and given: not an fp32 session under another name
            assert error > 1e-4
    monkeypatch.setattr(openvino_backend, "unavailable_reason", lambda: "the openvino package is not installed")
    state = providers.status(OPENVINO)
    assert not state.available and "onnxruntime_ep_openvino" in state.reason and "openvino package is not installed" in state.reason
    with pytest.raises(ProviderUnavailableError, match="not installed"):
        create_session(conv_model, SessionSettings(OPENVINO, "fp32"))


@pytest.mark.parametrize("vendor, vendor_id, reason", [
    ("AMD", 0x1022, "onnxruntime_ep_openvino offers Intel hardware only, and this machine has AMD CPU"),
    ("Intel", 0x8086, "onnxruntime_ep_openvino is registered but offers no device here")])
def test_why_the_plugin_offers_no_device_names_the_machines_hardware(monkeypatch, vendor, vendor_id, reason):
    """The plugin matches Intel hardware only (an AMD EPYC gets no device from it): the provider table says so
    rather than leaving the user to guess, and says OpenVINO's own runtime stands in."""
    from types import SimpleNamespace

    from recsm_export.runtime import openvino_backend

    cpu = SimpleNamespace(ep_name="CPUExecutionProvider", device=SimpleNamespace(vendor=vendor, vendor_id=vendor_id, type=SimpleNamespace(name="CPU")))
    monkeypatch.setattr(providers.ort, "get_ep_devices", lambda: [cpu])
    monkeypatch.setattr(providers, "_register_plugin", lambda provider: "")  # registered, as with the openvino extra
    monkeypatch.setattr(openvino_backend, "unavailable_reason", lambda: "")
    state = providers.status(OPENVINO)
    assert state.reason.startswith(reason) and state.reason.endswith("OpenVINO's own runtime runs it"), state.reason


def test_a_variant_this_cpu_cannot_compute_is_passed_over_for_the_next_listed_session(monkeypatch):
    """A bundle exported where OpenVINO's bf16 is native (AVX-512 BF16) lists it first; on a CPU without that arithmetic
    the runner takes the next listed session and says why, rather than an f32 session under the bf16 name."""
    from types import SimpleNamespace

    from recsm_export.runtime import openvino_backend, session_choice
    from recsm_export.runtime.manifest import Session

    monkeypatch.setattr(providers, "_devices", lambda provider: [])  # the plugin sees no device: OpenVINO's own runtime
    monkeypatch.setattr(openvino_backend, "precision_unavailable_reason",
                        lambda precision: "" if precision == "fp32" else f"this CPU has no {precision} arithmetic")
    bundle = SimpleNamespace(sessions=[Session(OPENVINO, "bf16", "bf16"), Session(OPENVINO, "fp32"), Session(providers.CPU, "fp32")])
    choice = session_choice.choose_session(bundle)
    assert (choice.settings.provider, choice.precision) == (OPENVINO, "fp32")
    assert "bf16) not here: this CPU has no bf16 arithmetic" in choice.note
    with pytest.raises(ValueError, match="no bf16 arithmetic"):
        session_choice.choose_session(bundle, precision="bf16")


@needs_openvino
def test_resume_on_another_provider_is_refused_like_another_precision(tmp_path):
    """Issue 56.5: a stream stopped on OpenVINO and resumed on the CPU provider (by --providers, or by a fallback)
    would be neither run; the resume file names the provider and another is refused before anything is written."""
    from typer.testing import CliRunner

    from recsm.data.clip_writer import write_side_by_side_video
    from recsm.data.synthetic import generate_clip
    from recsm_export.cli.run import app

    from .test_run_cli import SMALL_BUNDLE, _interrupted_run

    bundle = tmp_path / "bundle"
    shutil.copytree(SMALL_BUNDLE, bundle)
    manifest = json.loads((bundle / "manifest.json").read_text())
    manifest["sessions"] = [{"provider": OPENVINO, "precision": "fp32"}, {"provider": "CPUExecutionProvider", "precision": "fp32"}]
    (bundle / "manifest.json").write_text(json.dumps(manifest))
    video, out = write_side_by_side_video(generate_clip(920_200, 64, 128, 4), tmp_path / "clip.mkv"), tmp_path / "out"
    _interrupted_run(bundle, video, out, 2, providers=["openvino"])
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    run = lambda *extra: CliRunner().invoke(app, [str(bundle), "--video", str(video), "--out", str(out), "--threads", "1", "--resume", *extra])
    result = run("--providers", "cpu")
    assert result.exit_code == 1 and f"taken on {OPENVINO}, this runner runs on CPUExecutionProvider" in result.output, result.output
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert run("--providers", "openvino").exit_code == 0
