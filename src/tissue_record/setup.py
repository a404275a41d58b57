from setuptools import setup


PACKAGE = "tissue_record"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, f"{PACKAGE}.bag"],
    package_dir={"": "."},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    description="A run's files without ROS: run-folder layout, metrics, params files, bags",
    license="Apache-2.0",
)
