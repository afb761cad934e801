# Defaults of the perception node (ludo_perception.perception_node).
perception:
  ros__parameters:
    classifier: ''                # '' = <artifacts>/perception/split<k>/classifier.pt
    artifacts: artifacts
    split: 1
    use_mask: true                # read /ludo/camera/mask when the classifier's purifier needs it
    fallback_purifier: grabcut    # grabcut | none, when use_mask is false
    max_batch: 16
    threads: 1
    precision: auto               # auto | fp32 | bf16 (auto: bf16 where the CPU has AMX / AVX512-BF16)
    engine: auto                  # auto | torch | openvino | onnxruntime (auto: openvino if installed)
    expected_width: 0             # 0 = any size
    expected_height: 0
