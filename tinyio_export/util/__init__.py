"""What every layer of tinyio_export shares and no domain owns: files, errors, ONNX Runtime sessions,
batched torch runs, ONNX file helpers. Imports nothing else of the package."""
