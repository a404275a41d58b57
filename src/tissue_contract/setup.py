from setuptools import setup

PACKAGE = "tissue_contract"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, PACKAGE + ".runtime"],
    package_dir={"": "."},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    # What a tracker's own environment needs for every module of the contract (versions are
    # pinned in the repository's requirements.txt): numpy for the codecs, rclpy for the QoS
    # profiles, runtime.ros_node and tissue-doctor, the common_interfaces messages for the codecs.
    install_requires=["numpy>=1.26", "ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
    entry_points={"console_scripts": ["tissue-doctor = tissue_contract.runtime.doctor:main"]},
    zip_safe=True,
    description="The wire contract (grid, topic names, QoS, message codecs, target) and the "
                "runtime its nodes share (BLAS pinning, process lifetime, node runner, doctor)",
    license="Apache-2.0",
)
