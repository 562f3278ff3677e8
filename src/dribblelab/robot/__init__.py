"""The robot-side runtime: runs a shipped deployable policy (ONNX + sidecar) on a
Booster T1, or on a simulated one in another process, at 50 Hz.

It imports numpy and onnxruntime only (plus Booster's SDK or pyrealsense2 when
that transport is chosen): no torch, no mjlab, nothing of the training code. A
test checks that in a fresh interpreter.
"""
