
from setuptools import setup

PACKAGE = "tissue_foxglove"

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
    description="Foxglove WebSocket bridge for the graph (Foxglove SDK), its node and a protocol client",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'tissue-foxglove = tissue_foxglove.bridge_node:main',
        ],
    },
)
