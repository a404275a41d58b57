
from setuptools import setup

PACKAGE = "tissue_estimator"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, PACKAGE + ".training"],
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
            'tissue-train = tissue_estimator.training.cli:main',
        ],
        # The estimators, one line each (tissue_estimator.registry reads this group; a plugin
        # registers its own methods the same way), in METHODS order: Registration.order.
        "tissue_estimator.methods": [
            'residual_mlp = tissue_estimator.residual_mlp:REGISTRATION',
            'gaussian = tissue_estimator.gaussian:REGISTRATION',
            'learned = tissue_estimator.pca_latent:LEARNED',
            'pca_map = tissue_estimator.pca_latent:PCA_MAP',
            'naive = tissue_estimator.baselines:NAIVE',
            'oracle = tissue_estimator.baselines:ORACLE',
        ],
    },
)
