from setuptools import find_packages, setup

package_name = "tactile_iht"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=[package_name, package_name + ".*"]),
    package_data={package_name: ["data/*", "data/**/*"]},
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Tactile IHT maintainers",
    maintainer_email="tactile-iht@example.com",
    description="ROS-free core of the tactile in-hand translation system.",
    license="Apache-2.0",
)
