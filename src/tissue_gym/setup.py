
from setuptools import setup

PACKAGE = "tissue_gym"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    package_dir={"": "."},
    package_data={PACKAGE: ["models/*.safetensors"]},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    description="The sheet world as Gymnasium environments, the planners as policies, a learned "
                "policy and its planner node",
    license="Apache-2.0",
    entry_points={
        # Gymnasium 0.26-0.29 import this group's entry points at start-up (load_plugin_envs);
        # Gymnasium 1.x dropped that: gymnasium.make("tissue_gym:tissue_gym/SheetPaper-v0")
        # imports the module by the id's prefix (docs/gym.md).
        "gymnasium.envs": ["__root__ = tissue_gym.registration:register_envs"],
        "console_scripts": [
            'tissue-gym-planner = tissue_gym.policy_node:main',
            'tissue-gym-train = tissue_gym.train:main',
        ],
    },
)
