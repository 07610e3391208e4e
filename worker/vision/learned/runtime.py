"""A LiteRT (TensorFlow Lite) model that several threads may call at once.

A LiteRT ``Interpreter`` holds its tensors and is not safe to share between threads, so
:class:`TfliteModel` keeps one interpreter per calling thread (``threading.local``), each
made on the thread's first call. ``Interpreter.invoke`` releases the GIL, so a thread pool
runs several models in parallel.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
from ai_edge_litert.interpreter import Interpreter


class TfliteModel:
    """One ``.tflite`` model with one float input; outputs by tensor name.

    ``num_threads`` is LiteRT's thread count per call (1 when a pool parallelises the calls).
    """

    def __init__(self, path: Path, num_threads: int = 1) -> None:
        self.path = Path(path)
        self.num_threads = int(num_threads)
        self._local = threading.local()
        interpreter = self._interpreter()
        (inp,) = interpreter.get_input_details()
        self.input_shape: tuple[int, ...] = tuple(int(n) for n in inp["shape"])
        #: Output name -> shape, e.g. {"Identity": (1, 2254, 12), ...}.
        self.output_shapes: dict[str, tuple[int, ...]] = {
            d["name"]: tuple(int(n) for n in d["shape"]) for d in interpreter.get_output_details()
        }

    def _interpreter(self) -> Interpreter:
        interpreter = getattr(self._local, "interpreter", None)
        if interpreter is None:
            interpreter = Interpreter(model_path=str(self.path), num_threads=self.num_threads)
            interpreter.allocate_tensors()
            self._local.interpreter = interpreter
            self._local.input_index = interpreter.get_input_details()[0]["index"]
            self._local.outputs = [
                (d["name"], d["index"]) for d in interpreter.get_output_details()
            ]
        return interpreter

    def __call__(self, tensor: np.ndarray) -> dict[str, np.ndarray]:
        """Run the model on ``tensor`` (float32, the input shape); returns copies of the outputs."""
        interpreter = self._interpreter()
        interpreter.set_tensor(
            self._local.input_index, np.ascontiguousarray(tensor, dtype=np.float32)
        )
        interpreter.invoke()
        return {name: interpreter.get_tensor(index) for name, index in self._local.outputs}

    def output_named_by_shape(self, shape_tail: tuple[int, ...]) -> str:
        """The name of the one output whose shape ends with ``shape_tail``."""
        names = [n for n, s in self.output_shapes.items() if s[-len(shape_tail) :] == shape_tail]
        if len(names) != 1:
            raise ValueError(f"{self.path.name}: no single output of shape ...{shape_tail}")
        return names[0]
