from setuptools import setup

PACKAGE = "tissue_contract"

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
    description="The wire contract: grid, topic names, QoS, message codecs, target, throttle",
    license="Apache-2.0",
)
