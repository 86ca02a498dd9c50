"""Package data that lives outside the package: the built-in scenes and the mesh assets.

``scenes/`` and ``assets/`` stay at the top of the repository, where users look for them; a
wheel carries them as ``mjformation/_data/scenes`` and ``mjformation/_data/assets``
(``mjformation.core.paths`` finds either). Everything else is in pyproject.toml.
"""

from setuptools import find_packages, setup

DATA = {"mjformation._data.scenes": "scenes", "mjformation._data.assets": "assets"}

setup(
    packages=find_packages(include=["mjformation", "mjformation.*"]) + list(DATA),
    package_dir={**DATA},
    package_data={"mjformation": ["py.typed"], "mjformation._data.scenes": ["*.yaml"],
                  "mjformation._data.assets": ["*.stl", "*.obj", "*.py"]},
    include_package_data=False,
)
