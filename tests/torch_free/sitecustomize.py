"""On PYTHONPATH for the services that run from the torch-free image in tests: importing
torch or lerobot fails as it would there, where neither is installed."""

import sys

BLOCKED = ("torch", "torchvision", "lerobot")


class _NotInThisImage:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r} (torch-free image)", name=name)
        return None


sys.meta_path.insert(0, _NotInThisImage())
