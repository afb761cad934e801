"""The inference settings a user chooses (``--engine``, ``--precision``, node parameters engine and
precision), without torch: the ``ludo perception`` and ``ludo cache`` parsers read them, and a
usage error or ``--help`` need not import torch (about 2 s of CPU). ``inference`` acts on them.
"""

from __future__ import annotations

PRECISIONS = ('auto', 'fp32', 'bf16')
ENGINES = ('auto', 'torch', 'openvino', 'onnxruntime')
PRECISION_HELP = (
    'auto (bf16 where the CPU runs it natively: AMX / AVX512-BF16; else fp32), fp32, bf16'
)
ENGINE_HELP = 'auto (openvino when installed, else torch), torch, openvino, onnxruntime'
