"""The perception node's parameters, declared once (``ludo_msgs_py.params``).

Its own module rather than ``perception_core``: that one imports torch (through
``ludo_perception.data``), and the node's ``--help`` and the config test need only these.
"""

from __future__ import annotations

from ludo_msgs_py.params import NodeParams, Param

PERCEPTION_PARAMS = NodeParams(
    'perception',
    (
        Param('classifier', '', "checkpoint ('': ARTIFACTS/perception/split<k>/classifier.pt)"),
        Param('artifacts', 'artifacts', 'where the default checkpoint lives'),
        Param('split', 1, 'the split of the default checkpoint'),
        Param('use_mask', True, "read /ludo/camera/mask when the classifier's purifier needs it"),
        Param(
            'fallback_purifier', 'grabcut', 'grabcut | none: the purifier when use_mask is false'
        ),
        Param('max_batch', 16, 'frames classified in one pass when they queue up', low=1),
        Param('threads', 1, 'torch threads', low=1),
        Param(
            'precision',
            'auto',
            'auto | fp32 | bf16 (auto: bf16 where the CPU has AMX / AVX512-BF16)',
        ),
        Param(
            'engine', 'auto', 'auto | torch | openvino | onnxruntime (auto: openvino if installed)'
        ),
        Param('expected_width', 0, 'refuse images of another width (0 = any size)'),
        Param('expected_height', 0, 'refuse images of another height (0 = any size)'),
    ),
)
"""Every parameter of the perception node (executable ``perception``), its YAML and ``--help``."""
