"""RecSM Deploy: export RecSM to ONNX, validate, profile, bundle, and run it (runtime.py)."""
