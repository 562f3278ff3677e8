"""Deployment: ONNX export, viewer, videos, benchmark."""
