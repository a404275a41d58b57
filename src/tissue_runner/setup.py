from setuptools import setup


PACKAGE = "tissue_runner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, f"{PACKAGE}.replay"],
    package_dir={"": "."},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    description="The episode runner node (measured, recorded episodes) and bag replay",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'tissue-runner = tissue_runner.cli:main',
            'tissue-replay = tissue_runner.replay.cli:main',
        ],
    },
)
