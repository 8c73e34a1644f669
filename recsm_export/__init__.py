"""RecSM Deploy: export RecSM to ONNX, validate, profile, bundle (`export/`), and run it (`runtime/`, `stream/`, `fleet/`, `camera/`)."""
