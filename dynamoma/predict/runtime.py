"""The batch-1 sampling pass of a learned predictor, compiled once for fast inference.

A predictor that runs at every control step calls its network with one history at a time.
At that size the cost is the framework's per-operation overhead, not arithmetic, so the
whole pass (context encoder and every denoising step, :class:`~dynamoma.predict.core.Sampler`)
is handed to a runtime as one graph, built on the first batch-1 call:

* ``"onnxruntime"`` (the default): exported to ONNX in memory and run by ONNX Runtime's
  CPU provider. 1.1 ms against 3.1 ms for the frozen TorchScript graph, the shipped
  truncated-diffusion checkpoint, one thread, 2-core AMD EPYC container (docs/predict.md);
* ``"torchscript"``: traced, frozen and optimised for inference by TorchScript;
* ``"eager"``: no compilation (the PyTorch modules as they are).

``$DYNAMOMA_PREDICTOR_BACKEND`` sets the default (:func:`default_backend`): benchmark
records made before ONNX Runtime became the default used ``"torchscript"``, and replay
bit for bit only with it.

Both compiled graphs reproduce the eager modules to float32 rounding (tested within 1e-5
on the normalised trajectories); they are not bit-identical to each other. A graph that
cannot be built falls back to the eager modules with a warning (compilation is an
optimisation only). Batches of several histories always run eagerly.
"""

from __future__ import annotations

import io
import os
import warnings
from typing import Callable

import torch

from dynamoma.predict.core import CONTEXT_KEYS, PredictorCore, Sampler

__all__ = ["BACKENDS", "check_backend", "compile_sampler", "default_backend"]

#: The runtimes a predictor's batch-1 pass can run on (module docstring).
BACKENDS = ("onnxruntime", "torchscript", "eager")

#: The arguments of the compiled pass, in order: the context tensors, then the noise.
INPUT_NAMES = (*CONTEXT_KEYS, "noise")


def default_backend() -> str:
    """``$DYNAMOMA_PREDICTOR_BACKEND`` if set (checked), else ``"onnxruntime"``."""
    env = os.environ.get("DYNAMOMA_PREDICTOR_BACKEND")
    if not env:
        return "onnxruntime"
    try:
        return check_backend(env)
    except ValueError as exc:
        raise ValueError(f"$DYNAMOMA_PREDICTOR_BACKEND: {exc}") from None


def check_backend(backend: str) -> str:
    """``backend`` if it is one of :data:`BACKENDS`, else ``ValueError`` naming them."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown predictor backend {backend!r}; known: {', '.join(BACKENDS)}")
    return backend


def compile_sampler(core: PredictorCore, example: tuple[torch.Tensor, ...], backend: str,
                    num_threads: int | None = 1) -> Callable | None:
    """The sampling pass of ``core`` as one graph on ``backend`` (:data:`BACKENDS`), built
    from the example arguments ``example`` (:data:`INPUT_NAMES` order, batch 1): a callable
    ``(*args) -> (trajectories, logits)`` (torch tensors), or ``None`` for ``"eager"`` and
    when the graph cannot be built (a warning says why). ``num_threads``: ONNX Runtime's
    intra-op threads (``None``: its default, every core); TorchScript uses torch's."""
    if check_backend(backend) == "eager":
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the tracers' notes on constant shapes
            if backend == "torchscript":
                traced = torch.jit.trace(Sampler(core), example, check_trace=False)
                return torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
            return _onnx_session(core, example, num_threads)
    except Exception as exc:  # an optimisation only: the eager modules give the same answer
        warnings.warn(f"predictor: cannot build the {backend} graph ({type(exc).__name__}: {exc}); "
                      "running the eager PyTorch modules", RuntimeWarning, stacklevel=3)
        return None


def _onnx_session(core: PredictorCore, example: tuple[torch.Tensor, ...], num_threads: int | None) -> Callable:
    """Export the pass to ONNX (in memory) and wrap an ONNX Runtime session around it."""
    import onnxruntime as ort

    buf = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(Sampler(core).eval(), example, buf, input_names=list(INPUT_NAMES),
                          output_names=["trajectories", "logits"], dynamo=False, opset_version=17)
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.inter_op_num_threads = 1
    if num_threads:
        options.intra_op_num_threads = int(num_threads)
    options.log_severity_level = 3  # errors only: no notes on unused initialisers
    session = ort.InferenceSession(buf.getvalue(), options, providers=["CPUExecutionProvider"])
    # The exporter drops inputs the graph never reads (the regressor's noise placeholder).
    used = {i.name for i in session.get_inputs()}
    keep = [k for k, name in enumerate(INPUT_NAMES) if name in used]

    def run(*args: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        traj, logits = session.run(None, {INPUT_NAMES[k]: args[k].numpy() for k in keep})
        return torch.from_numpy(traj), torch.from_numpy(logits)

    return run
