
from setuptools import setup

PACKAGE = "tissue_estimator"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    package_dir={"": "."},
    package_data={PACKAGE: ['models/*.safetensors']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    description="Sheet state estimators (naive, oracle, PCA-MAP, learned) and the estimator node",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'tissue-estimator = tissue_estimator.estimator_node:main',
            'tissue-train = tissue_estimator.train:main',
        ],
    },
)
