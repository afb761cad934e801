"""How a frozen network runs: the engine (torch, OpenVINO, ONNX Runtime) and the precision.

``Inference(precision, engine)`` is the one setting behind ``Classifier.predict`` and
``FeatureBackbone.features`` (CLI ``--precision`` / ``--engine``, the perception node's
``precision`` / ``engine`` parameters). ``auto`` is the default of both:

* precision ``auto`` = ``bf16`` when this CPU runs bf16 natively (AMX or AVX512-BF16, asked of
  torch at run time: ``bf16_capability``), else ``fp32``; an explicit ``bf16`` on a CPU without
  it is refused (oneDNN would emulate it, slower than fp32);
* engine ``auto`` = OpenVINO when it is installed (the fastest path measured on this stack's
  CPU, README "Inference speed"), else torch.

Both ``auto`` choices apply to frozen networks only (no parameter requires grad: a loaded
checkpoint, a feature backbone). A network still being trained (``Classifier.create`` + the
training loop's validation) runs in torch fp32, exactly as it trains, whatever ``auto`` would
pick; explicit settings are always honoured. Torch runs channels-last, bf16 under
``torch.autocast``. OpenVINO and ONNX Runtime run a converted copy of the module, made on first
use and made again when the weights change (tensor version counters: in-place writes, as
optimizer steps and ``load_state_dict`` do; a module's tensors are listed the first time it
runs) or the thread count does. OpenVINO's converted model (IR) is kept under the user's cache
directory (``openvino/``, beside the dataset index; keyed by the module's structure and weights
and the OpenVINO version, the newest ``OV_CACHE_KEEP`` kept) with OpenVINO's own compiled-model
cache beside it, so a node's second start reads and compiles in ~0.05 s what took ~3-4 s to
trace, convert and compile (the graph's start-up, issue 21).
``describe`` says what actually ran: cache manifests and eval reports record it.
"""

from __future__ import annotations

import hashlib
import io
import os
import warnings
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ludo_perception.inference_options import ENGINES, PRECISIONS  # torch-free: the CLI reads them

# the modules an engine needs (onnx: torch.onnx.export writes the model ONNX Runtime runs)
_ENGINE_MODULES = {'openvino': ('openvino',), 'onnxruntime': ('onnxruntime', 'onnx')}


def bf16_capability() -> str | None:
    """'AMX' or 'AVX512-BF16' when torch (oneDNN) runs bf16 natively on this CPU, else None."""
    if not torch.backends.mkldnn.is_available():
        return None
    cpu = torch.cpu
    if getattr(cpu, '_is_amx_tile_supported', lambda: False)():
        return 'AMX'
    if getattr(cpu, '_is_avx512_bf16_supported', lambda: False)():
        return 'AVX512-BF16'
    return None


def engine_available(engine: str) -> bool:
    if engine == 'torch':
        return True
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in _ENGINE_MODULES[engine])


def resolve_precision(requested: str) -> str:
    """'fp32' or 'bf16' for a setting on this CPU."""
    if requested not in PRECISIONS:
        raise ValueError(f'precision {requested!r} is not one of {", ".join(PRECISIONS)}')
    if requested == 'fp32':
        return 'fp32'
    cap = bf16_capability()
    if requested == 'bf16' and cap is None:
        raise ValueError(
            'precision bf16: this CPU has neither AMX nor AVX512-BF16 (torch.cpu reports '
            'neither), bf16 would be emulated; use --precision fp32 or auto'
        )
    return 'bf16' if cap else 'fp32'


def resolve_engine(requested: str) -> str:
    if requested not in ENGINES:
        raise ValueError(f'engine {requested!r} is not one of {", ".join(ENGINES)}')
    if requested == 'auto':
        return 'openvino' if engine_available('openvino') else 'torch'
    if not engine_available(requested):
        raise ValueError(
            f'engine {requested}: needs the package(s) {" + ".join(_ENGINE_MODULES[requested])}, '
            'not installed (scripts/setup.sh installs openvino; onnxruntime + onnx are optional)'
        )
    return requested


# module -> (parameters, buffers), listed the first time it runs: walking the module tree at
# every call costs ~0.3-1 ms, as much as a batch-1 ResNet18 pass in bf16
_TENSORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _tensors(module: nn.Module) -> tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]:
    got = _TENSORS.get(module)
    if got is None:
        got = _TENSORS[module] = (tuple(module.parameters()), tuple(module.buffers()))
    return got


def is_frozen(module: nn.Module) -> bool:
    """No parameter requires grad: the weights are not being trained."""
    return not any(p.requires_grad for p in _tensors(module)[0])


def _weights_version(module: nn.Module) -> int:
    """Changes whenever a parameter or buffer is written in place (optimizer step, load)."""
    params, buffers = _tensors(module)
    return sum(t._version for t in params) + sum(t._version for t in buffers)


class _TorchRunner:
    def __init__(self, module: nn.Module, precision: str):
        self.module, self.precision = module, precision

    def __call__(self, x: torch.Tensor) -> np.ndarray:
        x = x.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            if self.precision == 'bf16':
                with torch.autocast('cpu', dtype=torch.bfloat16):
                    y = self.module(x)
            else:
                y = self.module(x)
        return y.float().numpy()


def _example(x: torch.Tensor) -> torch.Tensor:
    return torch.zeros((1, *x.shape[1:]), dtype=torch.float32)


OV_CACHE_KEEP = 8  # converted models kept in the cache (the newest; each is the weights' size)


def _ov_cache_dir() -> Path:
    from ludo_sim.dataset import default_cache_dir

    return default_cache_dir() / 'openvino'


def _ov_model_key(module: nn.Module, x: torch.Tensor) -> str:
    """What the converted model depends on: the module's structure and every tensor's value,
    the input shape and the OpenVINO and torch versions."""
    import openvino as ov

    h = hashlib.sha256()
    head = (ov.__version__, torch.__version__, type(module).__qualname__, repr(module))
    h.update(repr((*head, tuple(x.shape[1:]), module.training)).encode())
    for name, t in module.state_dict().items():
        h.update(f'{name}{tuple(t.shape)}{t.dtype}'.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:32]


def _ov_model(module: nn.Module, x: torch.Tensor, core: object) -> object:
    """The OpenVINO model of ``module``: read from the cache, else converted (and cached)."""
    import openvino as ov

    xml = _ov_cache_dir() / f'{_ov_model_key(module, x)}.xml'
    if xml.is_file():
        try:
            os.utime(xml)  # newest first when the cache is pruned
            return core.read_model(str(xml))
        except Exception:  # noqa: BLE001 - a damaged entry is converted again, never trusted
            pass
    example = _example(x)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter('ignore', FutureWarning)  # torch.jit.trace is deprecated
        # traced here without the trace check (a second forward pass: half the conversion)
        traced = torch.jit.trace(module, example, check_trace=False)
        model = ov.convert_model(
            traced, example_input=example, input=[ov.PartialShape([-1, *x.shape[1:]])]
        )
    _ov_save(model, xml)
    return model


def _ov_save(model: object, xml: Path) -> None:
    """Write the IR atomically (.bin, then .xml: a reader that sees the .xml has both; a
    second process writing the same model renames identical files), then prune."""
    import openvino as ov

    tmp = xml.with_name(f'.{xml.stem}.{os.getpid()}.xml')
    try:
        xml.parent.mkdir(parents=True, exist_ok=True)
        ov.save_model(model, str(tmp), compress_to_fp16=False)
        os.replace(tmp.with_suffix('.bin'), xml.with_suffix('.bin'))
        os.replace(tmp, xml)
        for pattern, keep in (('*.xml', OV_CACHE_KEEP), ('compiled/*', 4 * OV_CACHE_KEEP)):
            kept = sorted(xml.parent.glob(pattern), key=_mtime, reverse=True)
            for old in kept[keep:]:
                old.unlink(missing_ok=True)
                if old.suffix == '.xml':
                    old.with_suffix('.bin').unlink(missing_ok=True)
    except OSError:  # a read-only cache: convert every time, as before
        for leftover in (tmp, tmp.with_suffix('.bin')):
            leftover.unlink(missing_ok=True)


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:  # removed meanwhile by another process's pruning
        return 0.0


class _OpenVINORunner:
    def __init__(self, module: nn.Module, precision: str, x: torch.Tensor, threads: int):
        import openvino as ov

        core = ov.Core()
        # OpenVINO's own compiled-model cache (keyed by the model and the compile settings)
        core.set_property({'CACHE_DIR': str(_ov_cache_dir() / 'compiled')})
        model = _ov_model(module, x, core)
        compiled = core.compile_model(
            model,
            'CPU',
            {
                'INFERENCE_PRECISION_HINT': 'bf16' if precision == 'bf16' else 'f32',
                'INFERENCE_NUM_THREADS': threads,
                'PERFORMANCE_HINT': 'LATENCY',
                'ENABLE_CPU_PINNING': False,  # the cores are shared (torch's pool, other jobs)
            },
        )
        self.request = compiled.create_infer_request()

    def __call__(self, x: torch.Tensor) -> np.ndarray:
        self.request.infer({0: np.ascontiguousarray(x.numpy(), np.float32)})
        return np.array(self.request.get_output_tensor(0).data, np.float32)


class _OnnxRuntimeRunner:
    def __init__(self, module: nn.Module, precision: str, x: torch.Tensor, threads: int):
        if precision != 'fp32':
            raise ValueError('engine onnxruntime runs fp32 only on CPU (use --precision fp32)')
        import onnxruntime as ort

        buf = io.BytesIO()
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter('ignore', DeprecationWarning)  # the TorchScript exporter
            torch.onnx.export(
                module,
                (_example(x),),
                buf,
                dynamo=False,
                input_names=['x'],
                output_names=['y'],
                dynamic_axes={'x': {0: 'n'}, 'y': {0: 'n'}},
            )
        opts = ort.SessionOptions()
        opts.intra_op_num_threads, opts.inter_op_num_threads = threads, 1
        self.session = ort.InferenceSession(
            buf.getvalue(), opts, providers=['CPUExecutionProvider']
        )

    def __call__(self, x: torch.Tensor) -> np.ndarray:
        x = np.ascontiguousarray(x.numpy(), np.float32)
        return np.asarray(self.session.run(None, {'x': x})[0], np.float32)


@dataclass
class Inference:
    """The engine + precision a frozen network runs with; converted copies cached per module."""

    precision: str = 'auto'
    engine: str = 'auto'
    _runners: weakref.WeakKeyDictionary = field(
        default_factory=weakref.WeakKeyDictionary, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:  # a bad name fails when the setting is made
        for name, value, known in (
            ('precision', self.precision, PRECISIONS),
            ('engine', self.engine, ENGINES),
        ):
            if value not in known:
                raise ValueError(f'{name} {value!r} is not one of {", ".join(known)}')

    def check(self) -> Inference:
        """This setting, once checked that this machine can run it (ValueError says why not)."""
        resolve_engine(self.engine)
        resolve_precision(self.precision)
        return self

    def resolved(self, module: nn.Module) -> tuple[str, str]:
        """(engine, precision) this setting runs ``module`` with."""
        if is_frozen(module):
            return resolve_engine(self.engine), resolve_precision(self.precision)
        engine = 'torch' if self.engine == 'auto' else resolve_engine(self.engine)
        return engine, 'fp32' if self.precision == 'auto' else resolve_precision(self.precision)

    def describe(self, module: nn.Module) -> dict[str, str]:
        """What runs ``module``: recorded in cache fingerprints and eval reports."""
        engine, precision = self.resolved(module)
        return {'engine': engine, 'precision': precision}

    def run(self, module: nn.Module, x: torch.Tensor) -> np.ndarray:
        """float32 outputs of ``module`` (eval mode) on a float NCHW batch."""
        engine, precision = self.resolved(module)
        if engine == 'torch':
            return _TorchRunner(module, precision)(x)
        threads = torch.get_num_threads()
        key = (engine, precision, threads, tuple(x.shape[1:]), _weights_version(module))
        have = self._runners.get(module)
        if have is None or have[0] != key:
            cls = _OpenVINORunner if engine == 'openvino' else _OnnxRuntimeRunner
            self._runners[module] = have = (key, cls(module, precision, x, threads))
        return have[1](x)
