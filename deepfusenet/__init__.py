"""DeepFuseNet: two-stream (visual + thermal) CNN vegetation detection.

Sub-packages, by what they hold:

- ``models``: the Keras model builders (backbone, bottleneck, sparse autoencoder / SAFE-CNN,
  fine-tuned stream, fusion) and ``.keras`` saving/loading;
- ``data``: plants18 pairing, checks, the tf.data pipeline and its augmentation;
- ``training``: the staged trainer behind ``train.py``, resume, strategies, the run folder and
  its ``run.json`` contract (``RunInfo``), caches, evaluation, plots;
- ``export``: ONNX conversion, verification and quantisation behind ``export.py``;
- ``runtime``: the robot runtime (onnxruntime + NumPy + OpenCV, never TensorFlow);
- ``scenes``: full-frame experiments (window patches, window masks, Table 24, CWFID).

Importing ``deepfusenet`` or ``deepfusenet.runtime`` imports no TensorFlow; each sub-package lists
its public names in ``__all__`` and imports a module only when one of its names is used.
"""

__version__ = "0.1.0"
