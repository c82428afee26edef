"""Robot-side runtime (numpy + onnxruntime; never torch or numba): the ONNX policy loader.

:class:`mrnav_ros.runtime.policy.OnnxPolicy` loads a model exported by ``mrnav-export``, checks
it against the robot's team spec and computes clipped velocity commands.
"""
