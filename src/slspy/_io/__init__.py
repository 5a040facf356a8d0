"""Input and output below every component (private).

- :mod:`slspy._io.files`: the boundary check of output paths and atomic writes;
- :mod:`slspy._io.npz`: the ``.npz`` container, read defensively;
- :mod:`slspy._io.registry`: the kinds of saved objects, registered by their own classes;
- :mod:`slspy._io.codec`: value trees to an slspy file and back (:func:`write_file`, :func:`read_file`);
- :mod:`slspy._io.frozen`: read-only copies of value trees (:func:`frozen_copy`, :func:`thawed`).

Validation lives in :mod:`slspy._validation`. Nothing here imports a
component: :func:`slspy.persistence.load`, which needs them all, is the top layer.
"""

from slspy._io.files import atomic_write, check_output_path

__all__ = ["atomic_write", "check_output_path"]
