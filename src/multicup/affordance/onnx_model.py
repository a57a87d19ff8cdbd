"""The SG-U-Net++ as an ONNX graph: export (``multicup export-onnx``) and inference with onnxruntime.

Torch stays the network's home (training, the reference, the fallback); onnxruntime only runs a graph
exported from torch weights, with the same inputs (:func:`multicup.affordance.network.normalise_depth`)
and the same logits within 1e-4 (the tests compare them on a synthetic frame and the real Suction FCN
frame). On the project's 2-core box it was not faster than torch at the working pitch (0.93-1.37x
torch's time on the real frames, ``docs/benchmarks.md``), so torch runs unless a graph is asked for.

* Export needs the ``onnx`` package (to check the graph): ``pip install multicup[onnx]``.
* Inference needs ``onnxruntime``. :func:`load_network` runs a ``.onnx`` path given as the weights with
  it, and with ``runtime="auto"`` the bundled ``sgunetpp.onnx`` when it was exported from the bundled
  ``sgunetpp.pt``; otherwise torch runs.

The graph takes ``(1, C, H, W)`` float32 with ``H, W`` multiples of ``config.multiple`` (the padding of
:meth:`UNetPlusPlus.forward` is done by :class:`OnnxNetwork` in numpy) and gives ``(1, O, H, W)`` logits.
Its metadata hold the architecture config and the SHA-256 of the torch weights file it came from.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multicup.affordance.network import UNetPlusPlus, UNetPPConfig, default_model_path, load_default_model, load_model
from multicup.errors import ConfigError, ModelError
from multicup.outputs import file_sha256

#: ONNX opset of the exported graph (onnxruntime >= 1.14 runs it)
OPSET = 17
#: metadata keys of the exported graph
META_CONFIG, META_SOURCE = "multicup.config", "multicup.source_sha256"


def onnxruntime_available() -> bool:
    """onnxruntime can be imported."""
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def default_onnx_path() -> Path:
    """Where the bundled ONNX graph lives: ``multicup/data/models/sgunetpp.onnx`` (it may not exist)."""
    return default_model_path().with_suffix(".onnx")


def export_onnx(model: UNetPlusPlus, out: str | os.PathLike, *, source_sha256: str = "") -> Path:
    """Export ``model`` to an ONNX file at ``out`` (written atomically) and check the graph.

    Parameters
    ----------
    model : UNetPlusPlus (put in eval mode here)
    out : path of the ``.onnx`` file
    source_sha256 : str, keyword-only, the SHA-256 of the weights file the model came from (stored in the
        graph's metadata, so that :func:`load_network` pairs a graph with its weights)

    Raises
    ------
    ConfigError
        If the ``onnx`` package is not installed.
    """
    try:
        import onnx
    except ImportError:
        raise ConfigError("exporting to ONNX needs the onnx package: pip install 'multicup[onnx]'") from None
    import torch

    model.eval()
    m = model.config.multiple
    x = torch.zeros((1, model.config.in_channels, 4 * m, 6 * m))  # a multiple: no padding in the graph
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp, warnings.catch_warnings():
        # the tracer warns that the input checks and the padding branch of forward() become constants: the
        # graph takes multiples of config.multiple only, and OnnxNetwork pads in numpy
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        raw = Path(tmp) / "graph.onnx"
        torch.onnx.export(model, (x,), str(raw), input_names=["input"], output_names=["logits"], opset_version=OPSET,
                          dynamic_axes={"input": {2: "height", 3: "width"}, "logits": {2: "height", 3: "width"}},
                          dynamo=False)
        graph = onnx.load(str(raw))
        for key, value in ((META_CONFIG, json.dumps(model.config.model_dump())), (META_SOURCE, source_sha256)):
            entry = graph.metadata_props.add()
            entry.key, entry.value = key, value
        onnx.checker.check_model(graph)
        tmp_out = Path(tmp) / out.name
        onnx.save(graph, str(tmp_out))
        os.replace(tmp_out, out)
    return out


class OnnxNetwork:
    """An exported SG-U-Net++ run by onnxruntime; called like the torch model on a numpy input.

    Attributes
    ----------
    config : UNetPPConfig, the architecture (from the graph's metadata)
    path : Path of the graph
    source_sha256 : str, SHA-256 of the torch weights it was exported from ("" if not recorded)
    """

    def __init__(self, path: str | os.PathLike, threads: int | None = None, *, spinning: bool = False) -> None:
        try:
            import onnxruntime as ort
        except ImportError:
            raise ConfigError("running an ONNX network needs onnxruntime: pip install 'multicup[onnx]'") from None
        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"ONNX file {str(self.path)!r} does not exist")
        opts = ort.SessionOptions()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.intra_op_num_threads = threads if threads else _torch_threads()
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        # onnxruntime's pool threads spin after a run by default: they would take the cores from the planner
        # that runs next
        opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
        # without its arena, onnxruntime hands a run's buffers back, and the plan that follows reuses them
        # (with it, a process's peak memory was about 100 MB above torch's)
        opts.enable_cpu_mem_arena = False
        try:
            self._session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own classes for a corrupt or foreign file
            raise ModelError(f"cannot load ONNX file {str(self.path)!r} ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else ''})") from exc
        meta = self._session.get_modelmeta().custom_metadata_map
        if META_CONFIG not in meta:
            raise ModelError(f"{str(self.path)!r} is not a multicup SG-U-Net++ graph (no {META_CONFIG!r} metadata)")
        self.config = UNetPPConfig(**json.loads(meta[META_CONFIG]))
        self.source_sha256 = meta.get(META_SOURCE, "")
        self._input = self._session.get_inputs()[0].name

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(1, C, H, W) float32 -> (1, O, H, W) float32 logits (padded with zeros to the graph's multiple
        and cropped back, as :meth:`UNetPlusPlus.forward` does)."""
        C = self.config.in_channels
        if x.ndim != 4 or x.shape[:2] != (1, C):
            raise ModelError(f"network input must be (1, {C}, H, W), got {tuple(x.shape)}")
        H, W = x.shape[-2:]
        m = self.config.multiple
        ph, pw = (-H) % m, (-W) % m
        xin = np.zeros((1, C, H + ph, W + pw), np.float32) if (ph or pw) else np.ascontiguousarray(x, np.float32)
        if ph or pw:
            xin[..., :H, :W] = x
        return self._session.run(None, {self._input: xin})[0][..., :H, :W]


def _torch_threads() -> int:
    import torch

    return max(1, torch.get_num_threads())


def load_network(weights: str | os.PathLike | None = None, *, runtime: str | None = None) -> UNetPlusPlus | OnnxNetwork:
    """The network for inference: torch weights or an ONNX graph.

    Parameters
    ----------
    weights : path, optional; a ``.onnx`` graph runs with onnxruntime, anything else is a torch weights
        file (default: the bundled weights)
    runtime : None (default), "auto", "torch" or "onnx", keyword-only. None: by the file, onnxruntime for
        a ``.onnx`` graph, torch for anything else (the bundled weights included: on the project's 2-core
        box onnxruntime was not faster than torch, ``docs/benchmarks.md``). "auto" runs the bundled
        weights with onnxruntime when it is installed and the bundled ``sgunetpp.onnx`` was exported from
        them (checked by SHA-256), else with torch; "onnx" requires that (or a ``.onnx`` path).

    Raises
    ------
    ModelError, ConfigError
        As :func:`multicup.affordance.network.load_model`, or for a runtime that cannot run.
    """
    if runtime not in (None, "auto", "torch", "onnx"):
        raise ConfigError(f"runtime must be None, 'auto', 'torch' or 'onnx', got {runtime!r}")
    if runtime is None:
        is_graph = weights is not None and Path(weights).suffix.lower() == ".onnx"
        runtime = "onnx" if is_graph else "torch"
    if weights is not None and Path(weights).suffix.lower() == ".onnx":
        if runtime == "torch":
            raise ConfigError(f"weights {str(weights)!r} is an ONNX graph: it needs runtime 'onnx' or 'auto'")
        return OnnxNetwork(weights)
    if runtime == "torch":
        return load_model(weights) if weights is not None else load_default_model()
    if weights is None:
        graph = default_onnx_path()
        ok = graph.is_file() and default_model_path().is_file() and onnxruntime_available()
        if ok:
            net = OnnxNetwork(graph)
            if net.source_sha256 == file_sha256(default_model_path()):
                return net
            if runtime == "onnx":
                raise ModelError(f"{str(graph)!r} was not exported from the bundled weights: re-export it with "
                                 f"`multicup export-onnx --out {graph}`")
        elif runtime == "onnx":
            raise ConfigError("runtime 'onnx' needs onnxruntime and a bundled sgunetpp.onnx (multicup export-onnx)")
        return load_default_model()
    if runtime == "onnx":
        raise ConfigError("runtime 'onnx' needs a .onnx graph as the weights (multicup export-onnx --weights W)")
    return load_model(weights)


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_checked` wrote.

    Attributes
    ----------
    path : Path of the graph
    weights : str, the torch weights it came from
    size_bytes : int
    max_abs_diff : float, the largest difference of its logits from torch's on the test frame
    test_shape : (H, W) of the test frame, pixels
    """

    path: Path
    weights: str
    size_bytes: int
    max_abs_diff: float
    test_shape: tuple[int, int]


#: the largest logit difference from torch that an export may show on its test frame
MAX_LOGIT_DIFF = 1e-4


def export_checked(weights: str | os.PathLike | None, out: str | os.PathLike) -> ExportResult:
    """Export torch weights (None: the bundled ones) to ``out`` and check the graph's logits against torch's on
    a test frame (:func:`test_frame`).

    Raises
    ------
    ModelError
        If the logits differ by more than ``MAX_LOGIT_DIFF`` (the file is then removed).
    """
    import torch

    from multicup.affordance.network import normalise_depth

    src = Path(weights) if weights is not None else default_model_path()
    model = load_model(src)
    path = export_onnx(model, out, source_sha256=file_sha256(src))
    depth, fx = test_frame()
    x = normalise_depth(depth, model.config.depth_scale, fx if model.config.scale_channel else None)[None]
    with torch.inference_mode():
        ref = model(torch.from_numpy(x)).numpy()
    diff = float(np.abs(OnnxNetwork(path)(x) - ref).max())
    if not diff <= MAX_LOGIT_DIFF:
        path.unlink(missing_ok=True)
        raise ModelError(f"the exported graph's logits differ from torch's by {diff:.3g} (> {MAX_LOGIT_DIFF}): not written")
    return ExportResult(path, str(src), path.stat().st_size, diff, x.shape[-2:])


def test_frame(height: int = 250, width: int = 330) -> tuple[np.ndarray, float]:
    """A depth image (H, W) float32 metres of a tilted floor 0.8 m away with three boxes on it, noise and a
    band of missing readings, and its focal length (pixels): the export's check. The size is not a multiple
    of the network's, so the padding is checked too."""
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:height, 0:width]
    depth = 0.8 + 0.0004 * (v - height / 2) + rng.normal(0.0, 0.001, (height, width))
    for r0, c0, r1, c1, z in ((0.16, 0.15, 0.40, 0.42, 0.65), (0.48, 0.48, 0.80, 0.70, 0.70), (0.24, 0.70, 0.44, 0.88, 0.72)):
        box = (slice(int(r0 * height), int(r1 * height)), slice(int(c0 * width), int(c1 * width)))
        depth[box] = z + rng.normal(0.0, 0.001, depth[box].shape)
    depth[:, int(0.42 * width):int(0.44 * width) + 1] = 0.0
    return depth.astype(np.float32), 0.45 * width
