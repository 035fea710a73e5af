"""Build hook: ship the notebooks and their parameter profiles inside the wheel.

``notebooks/`` (beside the package in the repository) is copied to ``escherkit/notebooks/``
of the built package, so ``python -m escherkit.reports`` works from an installed copy.
Everything else is configured in pyproject.toml.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


class BuildPyWithNotebooks(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return  # an editable install reads notebooks/ of the checkout itself
        source, target = HERE / "notebooks", Path(self.build_lib) / "escherkit" / "notebooks"
        if not (source / "params").is_dir():
            raise FileNotFoundError(f"expected the notebooks and their profiles in {source}")
        shutil.rmtree(target, ignore_errors=True)
        (target / "params").mkdir(parents=True)
        for path in [*source.glob("[0-9][0-9]_*.ipynb"), *(source / "params").glob("*.json")]:
            shutil.copyfile(path, target / path.relative_to(source))


setup(cmdclass={"build_py": BuildPyWithNotebooks})
