"""Foundation: layout, ament_python packaging, colcon build, docker file, two-command setup."""
from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ('avplug_msgs_py', 'avplug_nodes', 'sim_bridge')
VENV_BIN = Path(sys.prefix) / 'bin'


def console_scripts(package: str) -> dict[str, str]:
    """name -> 'module:function' parsed from the package's setup.py (without running it)."""
    tree = ast.parse((ROOT / package / 'setup.py').read_text())
    scripts: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and re.fullmatch(
                r'[\w.-]+ = [\w.]+:\w+', node.value):
            name, target = (s.strip() for s in node.value.split('='))
            scripts[name] = target
    return scripts


def test_top_level_layout():
    for entry in ('ros_ws', 'avplug_nodes', 'avplug_msgs_py', 'sim_bridge', 'test', 'docker', 'README.md',
                  'Makefile', '.ci/run', 'requirements.txt'):
        assert (ROOT / entry).exists(), entry
    for package in PACKAGES:
        link = ROOT / 'ros_ws' / 'src' / package
        assert link.is_symlink() and link.resolve() == (ROOT / package).resolve(), link


@pytest.mark.parametrize('package', PACKAGES)
def test_ament_python_package(package):
    pkg = ROOT / package
    root = ET.parse(pkg / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == package
    assert root.find('export/build_type').text == 'ament_python'
    depends = {e.text for e in root if e.tag.endswith('depend')}
    assert 'rclpy' in depends
    if package != 'avplug_msgs_py':
        assert 'avplug_msgs_py' in depends
    if package == 'sim_bridge':
        assert 'avplug_nodes' in depends
    assert (pkg / 'resource' / package).is_file()
    cfg = (pkg / 'setup.cfg').read_text()
    assert f'script_dir=$base/lib/{package}' in cfg and f'install_scripts=$base/lib/{package}' in cfg
    assert (pkg / package / '__init__.py').is_file()


def test_every_console_script_resolves():
    """Each declared entry point names an importable module with that function (and is on the venv's PATH)."""
    import importlib

    for package in PACKAGES:
        for name, target in console_scripts(package).items():
            module_name, func = target.split(':')
            module = importlib.import_module(module_name)
            assert callable(getattr(module, func)), target
            assert (VENV_BIN / name).exists(), name


def test_contract_executables_declared():
    nodes = console_scripts('avplug_nodes')
    for exe in ('octree_mapper', 'target_detector', 'view_planner', 'suction_grasp_planner', 'arm_executive'):
        assert exe in nodes
    assert 'sim_bridge' in console_scripts('sim_bridge')
    assert 'avplug-bench' in console_scripts('sim_bridge')


def imported_modules(path: Path) -> list[str]:
    """Every module a Python file imports (absolute names, from its AST)."""
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    return names


def test_robot_side_never_imports_the_simulator():
    """Dependencies point one way: avplug_nodes and avplug_msgs_py never import sim_bridge or pybullet."""
    offenders = [f'{path.relative_to(ROOT)}: {n}'
                 for package in ('avplug_nodes', 'avplug_msgs_py') for path in (ROOT / package / package).rglob('*.py')
                 for n in imported_modules(path) if n.split('.')[0] in ('sim_bridge', 'pybullet')]
    assert not offenders, offenders


def test_the_contract_package_never_imports_the_nodes():
    """avplug_msgs_py is the bottom of the stack: it imports neither avplug_nodes nor sim_bridge (not even lazily)."""
    offenders = [f'{path.relative_to(ROOT)}: {n}' for path in (ROOT / 'avplug_msgs_py' / 'avplug_msgs_py').rglob('*.py')
                 for n in imported_modules(path) if n.split('.')[0] in ('avplug_nodes', 'sim_bridge')]
    assert not offenders, offenders


def test_nodes_import_no_other_node_and_the_simulator_no_benchmark():
    """No sideways imports: a node module uses the cores and the shared helpers, never another node; the sim_bridge
    node does not import the benchmark's modules."""
    node_modules = {p.stem for p in (ROOT / 'avplug_nodes' / 'avplug_nodes').glob('*_node.py')}
    offenders = [f'{path.name}: {n}' for path in (ROOT / 'avplug_nodes' / 'avplug_nodes').glob('*_node.py')
                 for n in imported_modules(path) if n.split('.')[-1] in node_modules]
    offenders += [f'sim_bridge/node.py: {n}' for n in imported_modules(ROOT / 'sim_bridge' / 'sim_bridge' / 'node.py')
                  if n.startswith('sim_bridge.inprocess') or n.startswith('sim_bridge.bench')]
    assert not offenders, offenders


def test_every_node_main_is_run_node():
    """One way to run a node: every node module's main() is a call of node_runner.run_node."""
    for path in [*(ROOT / 'avplug_nodes' / 'avplug_nodes').glob('*_node.py'), ROOT / 'sim_bridge' / 'sim_bridge' / 'node.py']:
        tree = ast.parse(path.read_text())
        main = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == 'main')
        calls = [n.func.id for n in ast.walk(main) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)]
        assert calls == ['run_node'], (path.name, calls)


def test_cores_are_ros_free():
    ros = ('rclpy', 'sensor_msgs', 'geometry_msgs', 'nav_msgs', 'std_msgs', 'std_srvs', 'visualization_msgs')
    offenders = [f'{path.name}: {n}' for path in (ROOT / 'avplug_nodes' / 'avplug_nodes' / 'core').rglob('*.py')
                 for n in imported_modules(path) if n.split('.')[0] in ros]
    assert not offenders, offenders


def _copy_packages(dst: Path) -> Path:
    ignore = shutil.ignore_patterns('*.egg-info', '__pycache__', 'build', 'install', 'log')
    for package in PACKAGES:
        shutil.copytree(ROOT / package, dst / package, ignore=ignore, symlinks=True)
    src = dst / 'ros_ws' / 'src'
    src.mkdir(parents=True)
    for package in PACKAGES:
        os.symlink(f'../../{package}', src / package)
    return dst / 'ros_ws'


def test_colcon_build_installs_every_executable(tmp_path):
    colcon = VENV_BIN / 'colcon'
    assert colcon.exists(), 'colcon-core is part of requirements.txt'
    ws = _copy_packages(tmp_path)
    env = dict(os.environ, COLCON_HOME=str(tmp_path / 'colcon_home'))
    result = subprocess.run([str(colcon), 'build'], cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    for package in PACKAGES:
        for exe in console_scripts(package):
            assert (ws / 'install' / package / 'lib' / package / exe).is_file(), f'{package}/{exe}'
    # the real-install data files where `ros2 launch avplug_nodes avplug.launch.py` and run_graph.sh --mode ros2
    # look for them (issue 13)
    for rel in ('avplug_nodes/share/avplug_nodes/launch/avplug.launch.py',
                'avplug_nodes/share/avplug_nodes/config/avplug.yaml',
                'avplug_msgs_py/share/avplug_msgs_py/config/fastdds_large_data.xml'):
        assert (ws / 'install' / rel).is_file(), rel
    assert (ws / 'install/avplug_nodes/share/avplug_nodes/launch/avplug.launch.py').read_bytes() == \
        (ROOT / 'avplug_nodes/launch/avplug.launch.py').read_bytes()
    # the install runs in the install's own environment: a console script from it imports its package from it, and
    # the ament index finds the share folders (what get_package_share_directory / `ros2 pkg prefix` use)
    share_probe = ('from ament_index_python.packages import get_package_share_directory as s; '
                   'print(s("avplug_nodes")); print(s("avplug_msgs_py"))')
    probe = subprocess.run(
        ['bash', '-c', f'source install/setup.bash && {ws}/install/sim_bridge/lib/sim_bridge/avplug-bench --help '
                       f'&& {VENV_BIN}/python -c \'{share_probe}\''],
        cwd=ws, capture_output=True, text=True, timeout=120, env=env)
    assert probe.returncode == 0, probe.stdout + probe.stderr
    assert 'rollouts' in probe.stdout
    assert probe.stdout.splitlines()[-2:] == [str(ws / 'install/avplug_nodes/share/avplug_nodes'),
                                              str(ws / 'install/avplug_msgs_py/share/avplug_msgs_py')]


def test_dockerfile_names_only_existing_executables():
    """No Docker engine runs here: check statically what the image would build and run."""
    text = (ROOT / 'docker' / 'Dockerfile').read_text()
    assert text.startswith('#') and re.search(r'^FROM ros:jazzy', text, re.M)
    assert re.search(r'\bcolcon\b[)"]* build', text)
    declared = {pkg: set(console_scripts(pkg)) for pkg in PACKAGES}
    named = re.findall(r'for exe in ([\w -]+);', text)
    assert named, 'the Dockerfile checks the node executables after colcon build'
    for exe in named[0].split():
        assert exe in declared['avplug_nodes'], exe
    for pkg, exe in re.findall(r'ros2 (?:run|pkg executables) (\w+)(?: \| grep -qw)? ?(\w+)?', text):
        assert pkg in PACKAGES, pkg
        if exe:
            assert exe in declared[pkg], f'{pkg} {exe}'
    for copied in re.findall(r'^COPY (?!--from=)(\S+)', text, re.M):  # COPY --from=<stage>: from the build stage
        assert (ROOT / copied).exists(), copied
    requirements = [line.split('==')[0] for line in (ROOT / 'docker' / 'requirements-docker.txt').read_text().splitlines()
                    if line.strip() and not line.startswith('#')]
    assert not [r for r in requirements if r.startswith('ros-')], 'the ROS image provides rclpy; pip must not shadow it'
    # the default command is the demo over `ros2 run` (run_graph.sh --mode ros2)
    cmd = re.search(r'^CMD (\[.*\])$', text, re.M)
    assert cmd and 'run_graph.sh' in cmd.group(1) and '"--mode", "ros2"' in cmd.group(1), cmd


def _pins(path: Path) -> dict[str, str]:
    """name (lower case) -> pinned version, from a requirements file."""
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split('#')[0].strip()
        if line:
            name, _, version = line.partition('==')
            assert version, f'{path.name}: {line} is not pinned'
            pins[name.strip().lower()] = version.strip()
    return pins


# package.xml keys the image's venv serves with pip (pinned) instead of rosdep -> their pip names
PIP_SERVED_KEYS = {'python3-numpy': 'numpy', 'python3-scipy': 'scipy', 'python3-opencv': 'opencv-python-headless',
                   'python3-matplotlib': 'matplotlib', 'python3-trimesh-pip': 'trimesh',
                   'python3-rosbags-pip': 'rosbags', 'python3-pybullet-pip': 'pybullet',
                   'python3-open3d-pip': 'open3d-cpu'}
# imports without a rosdep key (PIP_WITHOUT_KEY below) -> their pip names; ray is optional (guarded import)
PIP_NAMES_WITHOUT_KEY = {'numba': 'numba', 'octomap': 'octomap-python', 'mcap': 'mcap', 'foxglove': 'foxglove-sdk'}


def test_dockerfile_builds_a_system_site_packages_venv_and_runs_rosdep():
    """Issue 13: the image's Python deps live in a venv over the ROS install; rosdep installs the apt keys."""
    text = (ROOT / 'docker' / 'Dockerfile').read_text()
    # the RUN instructions, continuation lines joined (comments are not commands)
    run = '\n'.join(ln for ln in re.sub(r'\s*\\\n\s*', ' ', text).splitlines() if ln.startswith('RUN '))
    assert re.search(r'python3 -m venv --system-site-packages /opt/avplug-venv', run)
    assert 'rosdep update' in run
    m = re.search(r'rosdep install --from-paths ros_ws/src --ignore-src -y --rosdistro jazzy '
                  r'--skip-keys "([^"]+)"', run)
    assert m, 'rosdep install of the package.xml keys, with the pip-served keys skipped'
    skipped = set(m.group(1).split())
    keys = {e.text for pkg in PACKAGES for e in ET.parse(ROOT / pkg / 'package.xml').getroot()
            if e.tag.endswith('depend')}
    pip_keys = {k for k in keys if k.endswith('-pip')} | (keys & set(PIP_SERVED_KEYS))
    assert skipped == pip_keys, f'skip exactly the keys pip serves: {sorted(skipped ^ pip_keys)}'
    # pip only into the venv, never over the system's Python (and never apt's numpy-era scientific packages)
    assert 'PIP_BREAK_SYSTEM_PACKAGES' not in run and not re.search(r'(?<![\w/])pip3? install', run)
    assert re.search(r'/opt/avplug-venv/bin/pip install .*-r /tmp/requirements-docker\.txt', run)
    for apt_line in re.findall(r'apt-get install ([^&]+)', run):
        for key in PIP_SERVED_KEYS:
            assert not re.search(rf'(?<![\w-]){re.escape(key)}(?![\w-])', apt_line), f'{key} is served by pip'
    # what rosdep skips, and what has no key at all, comes pinned from requirements-docker.txt (requirements.txt's pins)
    docker_pins, venv_pins = _pins(ROOT / 'docker' / 'requirements-docker.txt'), _pins(ROOT / 'requirements.txt')
    needed = {PIP_SERVED_KEYS[k] for k in skipped}
    for module in PIP_WITHOUT_KEY - {'ray'}:
        assert module in PIP_NAMES_WITHOUT_KEY, f'{module}: add its pip name to PIP_NAMES_WITHOUT_KEY'
        needed.add(PIP_NAMES_WITHOUT_KEY[module])
    assert needed <= set(docker_pins), f'not in docker/requirements-docker.txt: {sorted(needed - set(docker_pins))}'
    for name, version in docker_pins.items():
        assert venv_pins.get(name, version) == version, f'{name}: {version} here, {venv_pins[name]} in requirements.txt'
    # colcon runs under the venv's python (ament_python's executables get its #! line)
    assert re.search(r'source /opt/avplug-venv/bin/activate && cd ros_ws && python3 "\$\(command -v colcon\)" build',
                     run)
    entry = (ROOT / 'docker' / 'entrypoint.sh').read_text()
    order = [entry.find(s) for s in ('source /opt/ros/jazzy/setup.bash', 'source /opt/avplug-venv/bin/activate',
                                     'source /avplug/ros_ws/install/setup.bash')]
    assert -1 not in order and order == sorted(order), 'entrypoint: ROS, then the venv, then the workspace'


def test_docker_run_lines_give_fastdds_its_shared_memory():
    """The Fast DDS profile's 128 MB segments do not fit Docker's default 64 MB /dev/shm: every documented
    `docker run` (the Dockerfile's header, the README section) passes --shm-size, big enough for several segments."""
    segment = int(ET.parse(ROOT / 'avplug_msgs_py' / 'avplug_msgs_py' / 'config' / 'fastdds_large_data.xml')
                  .getroot().find('.//{*}segment_size').text)
    units = {'': 1, 'b': 1, 'k': 2 ** 10, 'm': 2 ** 20, 'g': 2 ** 30}
    docs = [ROOT / 'docker' / 'Dockerfile'] + [p for p in (ROOT / 'docs' / 'readme_sections').glob('real_install.md')]
    runs = [(p.name, line) for p in docs for line in p.read_text().splitlines() if re.search(r'\bdocker run\b', line)]
    assert any(name == 'Dockerfile' for name, _ in runs), 'the Dockerfile header documents docker run'
    for name, line in runs:
        m = re.search(r'--shm-size[= ](\d+)([bkmg]?)\b', line)
        assert m, f'{name}: {line.strip()}'
        assert int(m.group(1)) * units[m.group(2)] >= 4 * segment, f'{name}: --shm-size too small for the profile'


def test_fastdds_profile_parses_and_waits_for_service_clients():
    """Fast DDS parses the whole profile: an XML error drops the file's profiles and is only logged, so the graph
    would silently fall back to UDP fragments. Services' response writers wait seconds, not Fast DDS's 100 ms, for
    a client's reader to be matched (see the file)."""
    profile = ROOT / 'avplug_msgs_py' / 'avplug_msgs_py' / 'config' / 'fastdds_large_data.xml'
    service = ET.parse(profile).getroot().find(".//{*}data_writer[@profile_name='service']")
    assert service is not None and int(service.find('.//{*}max_blocking_time/{*}sec').text) >= 1
    code = 'import rclpy; rclpy.init(); n = rclpy.create_node("profile_check"); n.destroy_node(); rclpy.shutdown()'
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile)))
    assert proc.returncode == 0, proc.stderr
    assert 'XMLPARSER' not in proc.stdout + proc.stderr, proc.stderr


def test_dockerignore_keeps_local_state_out_of_the_build_context():
    path = ROOT / '.dockerignore'
    assert path.is_file()
    entries = {line.strip().rstrip('/') for line in path.read_text().splitlines()
               if line.strip() and not line.startswith('#')}
    for needed in ('.git', '.venv', 'ros_ws/build', 'ros_ws/install', 'ros_ws/log', 'demo_out', 'bench_out'):
        assert needed in entries, needed
    assert {'**/__pycache__', '**/*.pyc'} <= entries


def test_bootstrap_second_run_is_a_no_op():
    """With nothing changed, the stamp makes the setup step skip pip entirely (prints nothing, exits 0)."""
    result = subprocess.run(['bash', str(ROOT / 'scripts' / 'bootstrap.sh')], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    assert 'installing' not in result.stderr, result.stderr


def test_readme_gives_the_two_commands():
    text = (ROOT / 'README.md').read_text()
    assert 'make demo' in text and 'make test' in text
    ci = (ROOT / '.ci' / 'run').read_text()
    assert 'make test' in ci


# import name -> the package.xml key that provides it (ROS packages are their own key)
IMPORT_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml', 'cv2': 'python3-opencv',
               'matplotlib': 'python3-matplotlib', 'trimesh': 'python3-trimesh-pip', 'open3d': 'python3-open3d-pip',
               'pybullet': 'python3-pybullet-pip', 'rosbags': 'python3-rosbags-pip'}
PIP_WITHOUT_KEY = {'numba', 'octomap', 'mcap', 'ray', 'foxglove'}  # no rosdep key: docker/requirements (ray: optional,
# guarded; foxglove: foxglove-sdk, the live view)


@pytest.mark.parametrize('package', PACKAGES)
def test_every_third_party_import_is_declared_in_package_xml(package):
    """Issue 13: what a package imports, its package.xml declares (so rosdep installs it on a real Jazzy)."""
    mods = set()
    for f in (ROOT / package / package).rglob('*.py'):
        for n in ast.walk(ast.parse(f.read_text())):
            if isinstance(n, ast.Import):
                mods |= {a.name.split('.')[0] for a in n.names}
            elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                mods.add(n.module.split('.')[0])
    mods -= set(sys.stdlib_module_names) | set(PACKAGES) | PIP_WITHOUT_KEY
    root = ET.parse(ROOT / package / 'package.xml').getroot()
    depends = {e.text for e in root if e.tag.endswith('depend')}
    missing = sorted(m for m in mods if IMPORT_KEYS.get(m, m) not in depends)
    assert not missing, f'{package} imports {missing} without a package.xml depend'
