from setuptools import setup

PACKAGE = "tissue_baselines"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    package_dir={"": "."},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    # Everything it imports is already in the project's venv (requirements.txt pins numpy and
    # scipy; tissue_contract and tissue_estimator are the project's own packages).
    install_requires=["setuptools", "numpy", "scipy", "tissue_contract", "tissue_estimator"],
    zip_safe=True,
    description="Example estimator plugin: inverse-distance weighting (idw) and thin-plate "
                "spline (tps) interpolation of the observed displacements",
    license="Apache-2.0",
    entry_points={
        # The plugin protocol: each entry point names a factory make(scenario) -> estimator.
        "tissue_estimator.methods": [
            "tps = tissue_baselines.tps:make",
            "idw = tissue_baselines.idw:make",
        ],
    },
)
