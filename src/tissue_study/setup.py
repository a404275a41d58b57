from setuptools import setup


PACKAGE = "tissue_study"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, f"{PACKAGE}.graphs", f"{PACKAGE}.report", f"{PACKAGE}.experiment"],
    package_dir={"": "."},
    package_data={PACKAGE: ['config/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    description="The study: conditions, launching graphs, the report and the experiment",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'tissue-graph = tissue_study.graphs.graph:main',
            'tissue-experiment = tissue_study.experiment.cli:main',
            'tissue-report = tissue_study.report:main',
            'tissue-sweep = tissue_study.experiment.sweep_cli:main',
        ],
    },
)
