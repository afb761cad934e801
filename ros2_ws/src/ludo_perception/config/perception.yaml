# perception node defaults, generated from ludo_perception.perception_params.PERCEPTION_PARAMS
# (edit that, then run `python tests/test_node_params.py --write`). Override with
# --ros-args -p NAME:=VALUE or another --params-file; every node also takes `executor`
# (single | events).
perception:
  ros__parameters:
    # checkpoint ('': ARTIFACTS/perception/split<k>/classifier.pt)
    classifier: ''
    # where the default checkpoint lives
    artifacts: 'artifacts'
    # the split of the default checkpoint
    split: 1
    # read /ludo/camera/mask when the classifier's purifier needs it
    use_mask: true
    # grabcut | none: the purifier when use_mask is false
    fallback_purifier: 'grabcut'
    # frames classified in one pass when they queue up (>= 1)
    max_batch: 16
    # torch threads (>= 1)
    threads: 1
    # auto | fp32 | bf16 (auto: bf16 where the CPU has AMX / AVX512-BF16)
    precision: 'auto'
    # auto | torch | openvino | onnxruntime (auto: openvino if installed)
    engine: 'auto'
    # refuse images of another width (0 = any size)
    expected_width: 0
    # refuse images of another height (0 = any size)
    expected_height: 0
