"""A frozen torch network run by ONNX Runtime: the encoder's `runtime: onnxruntime` option.

The network is exported once, in memory, from the weights already loaded (nothing is written
to disk or downloaded), with a dynamic row count. ONNX Runtime's CPU kernels for the
EfficientNet-Lite stem, depthwise and 1×1 convolutions are 2-4× faster than torch's oneDNN
path on one thread here (docs/performance.md). They give other bits than torch (about 2e-6
relative on the latent), so the runtime is an encoder option: it is part of the encoder's
identity (a latent cache or a calibration made with one runtime is never read for the other),
and a checkpoint records which one its figures were measured with.

Numerics: a session's intra-op thread count is fixed when it is made, so there is one session
per thread count, chosen by torch's current count (batch_invariance.Numerics pins it around
every call); sessions run sequentially with inter-op parallelism off. Batch invariance is not
assumed: the encoder's call sizes are probed on these kernels like on torch's.
"""

from __future__ import annotations

import io
import threading
import warnings

import numpy as np
import torch

from dream2reward.foundations.errors import CheckpointError, MissingExtraError


class OnnxGraph:
    """`fn(x)` for x (N, ...) float32 -> (N, ...) float32, run by ONNX Runtime."""

    def __init__(self, module: torch.nn.Module, example: torch.Tensor):
        try:
            import onnxruntime
        except ImportError:
            raise MissingExtraError(
                "the encoder option runtime=onnxruntime needs the onnxruntime package; "
                "reinstall dream2reward (from a checkout: pip install -c constraints.txt -e .) "
                "or use runtime=torch"
            ) from None
        self._ort = onnxruntime
        buf = io.BytesIO()
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # the exporter's deprecation notices and hints
            try:
                _export(module, example, buf)
            except Exception as e:  # the exporter is torch's, deprecated in 2.13
                raise CheckpointError(
                    f"could not export the encoder for ONNX Runtime ({type(e).__name__}: {e}); "
                    "use the encoder option runtime=torch"
                ) from None
        self.model = buf.getvalue()
        self._sessions: dict[int, object] = {}
        self._lock = threading.Lock()

    def session(self, threads: int):
        s = self._sessions.get(threads)
        if s is None:
            with self._lock:
                s = self._sessions.get(threads)
                if s is None:
                    ort = self._ort
                    opts = ort.SessionOptions()
                    opts.intra_op_num_threads = threads
                    opts.inter_op_num_threads = 1
                    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
                    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
                    opts.log_severity_level = 3
                    # threads > 1: no busy-waiting pool beside torch's between calls
                    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
                    s = ort.InferenceSession(self.model, opts, providers=["CPUExecutionProvider"])
                    self._sessions[threads] = s
        return s

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        rows = np.ascontiguousarray(x.detach().numpy(), dtype=np.float32)
        (y,) = self.session(torch.get_num_threads()).run(None, {"x": rows})
        return torch.from_numpy(y)


def _export(module: torch.nn.Module, example: torch.Tensor, buf: io.BytesIO) -> None:
    """The module as ONNX (opset 17) into `buf`, with a dynamic row count."""
    torch.onnx.export(
        module,
        (example.contiguous(),),
        buf,
        input_names=["x"],
        output_names=["y"],
        dynamic_axes={"x": {0: "n"}, "y": {0: "n"}},
        opset_version=17,
        dynamo=False,
    )
