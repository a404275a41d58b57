from glob import glob

from setuptools import setup

PACKAGE = "tissue_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    package_dir={"": "."},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    description="The simulator: the sheet world (SheetWorld) and its node",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'tissue-sim = tissue_sim.sim_node:main',
        ],
    },
)
