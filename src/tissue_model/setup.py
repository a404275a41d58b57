from setuptools import setup

PACKAGE = "tissue_model"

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
    description="The sheet model: physics, exposure, scenarios, sensor model, grasp rule",
    license="Apache-2.0",
)
