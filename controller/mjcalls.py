"""MuJoCo's per-tick functions, called without letting go of Python's interpreter lock.

The ``mujoco`` bindings release the lock around every call. In a process with other busy
threads (the web server, the dashboard) each release is a hand-over: the control thread
then waits for the lock again, up to a switch interval (``sys.setswitchinterval``) per
call, and a tick makes several calls. Measured with one busy thread and a 0.2 ms interval
(``python examples/interpreter_lock.py``): ``mj_step`` through the bindings 321-396 µs a
call, through this module 57-66 µs (alone both about 25 µs). These calls take
microseconds; holding the lock through them is cheaper than giving it away.

The functions are the same library the bindings load (``ctypes.PyDLL`` keeps the lock).
An ``mju_error`` inside one of them (MuJoCo's fatal errors: an exhausted arena, a corrupt
model) would end the process instead of raising; they do not happen on the per-tick
functions of a model that compiled and stepped once, and a bad state is a MuJoCo
*warning* (the backend checks those every tick).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import mujoco


def mujoco_library_path() -> str:
    """The MuJoCo shared library the ``mujoco`` package loaded."""
    return str(Path(mujoco.__file__).parent / f"libmujoco.so.{mujoco.__version__}")


def mujoco_library() -> ctypes.PyDLL:
    """That library, for calls that keep the interpreter lock."""
    return _LIB


_LIB = ctypes.PyDLL(mujoco_library_path())
for _name in ("mj_step", "mj_step1", "mj_step2", "mj_kinematics", "mj_subtreeVel"):
    getattr(_LIB, _name).restype = None


class MjCalls:
    """The per-tick MuJoCo functions bound to one model and data.

    Args:
        keep_lock: Through ``ctypes.PyDLL``, keeping the interpreter lock (the control loop).
            False: through the ``mujoco`` bindings, which let it go during each call, for a
            process whose other threads must answer while the physics runs (the virtual
            Dynamixel robot serves its bus from another thread).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, *, keep_lock: bool = True) -> None:
        self.keep_lock = keep_lock
        self._objects = (model, data)  # the pointers below live as long as these do
        if keep_lock:
            self._m, self._d, lib = ctypes.c_void_p(model._address), ctypes.c_void_p(data._address), _LIB
        else:
            self._m, self._d, lib = model, data, mujoco  # the bindings have the same names
        self._step, self._step1, self._step2 = lib.mj_step, lib.mj_step1, lib.mj_step2
        self._kinematics, self._subtree_vel = lib.mj_kinematics, lib.mj_subtreeVel

    def step(self, nstep: int = 1) -> None:
        if nstep <= 0:
            return
        if not self.keep_lock:
            self._step(self._m, self._d, nstep)
            return
        m, d, f = self._m, self._d, self._step
        for _ in range(nstep):
            f(m, d)

    def step1(self) -> None:
        self._step1(self._m, self._d)

    def step2(self) -> None:
        self._step2(self._m, self._d)

    def kinematics(self) -> None:
        self._kinematics(self._m, self._d)

    def subtree_vel(self) -> None:
        self._subtree_vel(self._m, self._d)
