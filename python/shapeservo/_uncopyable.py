"""A base for objects that hold the Rust core's state: no pickling, no copies."""

from __future__ import annotations

from typing import NoReturn


class Uncopyable:
    """Refuses pickle, ``copy.copy`` and ``copy.deepcopy`` naming why: the object holds the Rust core's state
    (a tracker's shape, a controller's buffers), which is neither picklable nor safe to share; a shallow
    copy would share it, so that using the copy changed the original."""

    __slots__ = ()

    def __reduce__(self) -> NoReturn:
        raise TypeError(
            f"a {type(self).__name__} holds the Rust core's state and cannot be pickled or copied; pickle what "
            "it was built from (the template, the camera, the options) and build another"
        )

    def __copy__(self) -> NoReturn:
        self.__reduce__()

    def __deepcopy__(self, memo: object) -> NoReturn:
        self.__reduce__()
