
from setuptools import setup

PACKAGE = "tissue_planner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    package_dir={"": "."},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    description="Sampling-based retraction planner and its node",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'tissue-planner = tissue_planner.planner_node:main',
        ],
    },
)
