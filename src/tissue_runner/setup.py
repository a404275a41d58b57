
from setuptools import setup

PACKAGE = "tissue_runner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, f"{PACKAGE}.report"],
    package_dir={"": "."},
    package_data={PACKAGE: ['config/*.yaml', 'config/*.json']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    description="Episode runner, MCAP recording, graph launcher, replay and the experiment",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'tissue-runner = tissue_runner.runner_cli:main',
            'tissue-graph = tissue_runner.graph:main',
            'tissue-replay = tissue_runner.replay:main',
            'tissue-experiment = tissue_runner.experiment_cli:main',
            'tissue-report = tissue_runner.report:main',
        ],
    },
)
