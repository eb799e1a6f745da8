"""Foundation: the ROS 2 launch file avplug_nodes/launch/avplug.launch.py, checked statically.

No launch / launch_ros wheels exist for the development machine, so the file is parsed (ast), never imported. It must
start the graph ros_ws/run_graph.sh starts (plus the live view), with the same parameters file, arguments and
defaults, name only executables the packages declare, and be installed by setup.py next to the parameters file.
(That the installed tree holds them is checked by test_foundation_layout.py's colcon build.)
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAUNCH_FILE = ROOT / 'avplug_nodes' / 'launch' / 'avplug.launch.py'
LAUNCHER = ROOT / 'ros_ws' / 'run_graph.sh'
PARAMS_SRC = ROOT / 'avplug_nodes' / 'avplug_nodes' / 'config' / 'avplug.yaml'
PROFILE_SRC = ROOT / 'avplug_msgs_py' / 'avplug_msgs_py' / 'config' / 'fastdds_large_data.xml'
EPISODE_KEYS = {'scene', 'tier', 'seed', 'policy', 'target', 'use_sim_time'}


def console_scripts(package: str) -> set[str]:
    """The console_scripts names a package's setup.py declares (parsed, as test_foundation_layout does)."""
    tree = ast.parse((ROOT / package / 'setup.py').read_text())
    return {n.value.split('=')[0].strip() for n in ast.walk(tree) if isinstance(n, ast.Constant)
            and isinstance(n.value, str) and re.fullmatch(r'[\w.-]+ = [\w.]+:\w+', n.value)}


def _tree() -> ast.Module:
    return ast.parse(LAUNCH_FILE.read_text(), filename=str(LAUNCH_FILE))


def _func_name(call: ast.Call) -> str:
    f = call.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ''


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and _func_name(n) == name]


def _kw(call: ast.Call, name: str):
    return next((k.value for k in call.keywords if k.arg == name), None)


def _const(node) -> object:
    assert isinstance(node, ast.Constant), ast.dump(node)
    return node.value


def _assignments(tree: ast.AST) -> dict[str, ast.AST]:
    """name -> the value last assigned to it (single-target assignments anywhere in the file)."""
    out = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.Assign) and len(n.targets) == 1 and isinstance(n.targets[0], ast.Name):
            out[n.targets[0].id] = n.value
    return out


def _is_launch_config(node, arg: str) -> bool:
    return (isinstance(node, ast.Call) and _func_name(node) == 'LaunchConfiguration' and bool(node.args)
            and isinstance(node.args[0], ast.Constant) and node.args[0].value == arg)


def _refers_to_config(node, arg: str, names: dict[str, ast.AST]) -> bool:
    """node is LaunchConfiguration(arg), a variable holding it, or a ParameterValue of either."""
    if isinstance(node, ast.Name) and node.id in names:
        node = names[node.id]
    if isinstance(node, ast.Call) and _func_name(node) == 'ParameterValue' and node.args:
        return _refers_to_config(node.args[0], arg, names)
    return _is_launch_config(node, arg)


def _nodes(tree) -> dict[str, ast.Call]:
    """executable -> its Node(...) call."""
    out = {}
    for call in _calls(tree, 'Node'):
        exe = _const(_kw(call, 'executable'))
        assert exe not in out, f'two Nodes run {exe}'
        out[exe] = call
    return out


def _launch_arguments(tree) -> dict[str, ast.Call]:
    return {_const(c.args[0] if c.args else _kw(c, 'name')): c for c in _calls(tree, 'DeclareLaunchArgument')}


def _run_graph_nodes() -> set[tuple[str, str]]:
    """(package, executable) of every node run_graph.sh starts (its start_node / node_argv lines)."""
    text = LAUNCHER.read_text()
    found = set(re.findall(r'^\s*(?:start_node|node_argv) (\w+) (\w+)', text, re.M))
    assert len(found) >= 6, found
    return found


def _run_graph_defaults() -> dict[str, str]:
    text = LAUNCHER.read_text()
    lines = [ln for ln in text.splitlines() if ln.startswith(('SCENE=', 'SENSING='))]
    defaults = dict(kv.split('=', 1) for ln in lines for kv in ln.split())
    live = re.search(r'\bLIVE_PORT=(\d+)', text)
    return {'scene': defaults['SCENE'], 'tier': defaults['TIER'], 'seed': defaults['SEED'],
            'policy': defaults['POLICY'], 'target': defaults['TARGET'], 'sensing': defaults['SENSING'],
            'arm': defaults['ARM'], 'live_port': live.group(1) if live else None}


def _run_graph_choices(var: str) -> list[str]:
    m = re.search(r'case "\$' + var + r'" in ([\w|]+)\)', LAUNCHER.read_text())
    assert m, var
    return m.group(1).split('|')


def test_launch_file_compiles_and_defines_generate_launch_description():
    tree = _tree()
    compile(tree, str(LAUNCH_FILE), 'exec')
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description' for n in tree.body)
    imported = {(n.module, a.name) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    for needed in [('launch', 'LaunchDescription'), ('launch.actions', 'DeclareLaunchArgument'),
                   ('launch.substitutions', 'LaunchConfiguration'), ('launch_ros.actions', 'Node')]:
        assert needed in imported, needed
    # the graph never imports the simulator or the nodes' modules at launch time
    modules = {n.module.split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    modules |= {a.name.split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert modules <= {'os', 'time', 'launch', 'launch_ros', 'ament_index_python', 'avplug_msgs_py'}, modules


def test_package_xml_declares_what_the_launch_file_imports():
    import xml.etree.ElementTree as ET

    tree = _tree()
    modules = {n.module.split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} - {'os', 'time'}
    root = ET.parse(ROOT / 'avplug_nodes' / 'package.xml').getroot()
    depends = {e.text for e in root if e.tag.endswith('depend')}
    assert (modules | {'ros2launch'}) - {'avplug_msgs_py'} <= depends, sorted(modules - depends)


def test_every_node_names_a_declared_executable():
    tree = _tree()
    declared = {pkg: set(console_scripts(pkg)) for pkg in ('avplug_nodes', 'sim_bridge')}
    nodes = _nodes(tree)
    assert nodes
    for exe, call in nodes.items():
        pkg = _const(_kw(call, 'package'))
        assert pkg in declared and exe in declared[pkg], f'{pkg} {exe} is not a console script of {pkg}'
    # the recorder: ExecuteProcess of avplug-bag record, as run_graph.sh records
    for call in _calls(tree, 'ExecutableInPackage'):
        pkg, exe = _const(_kw(call, 'package')), _const(_kw(call, 'executable'))
        assert exe in declared[pkg], f'{pkg} {exe}'


def test_nodes_are_the_graph_run_graph_starts_plus_the_live_view():
    tree = _tree()
    launched = {(_const(_kw(c, 'package')), exe) for exe, c in _nodes(tree).items()}
    expected = _run_graph_nodes() | {('avplug_nodes', 'avplug_live')}
    assert launched == expected
    assert {'sim_bridge', 'octree_mapper', 'target_detector', 'suction_grasp_planner', 'view_planner',
            'arm_executive'} <= {exe for _, exe in launched}


def test_every_node_gets_the_params_file_the_episode_and_respawn():
    tree = _tree()
    names = _assignments(tree)
    episode = names.get('episode')
    assert isinstance(episode, ast.Dict), 'the parameters every node gets: a dict named episode'
    keys = {_const(k) for k in episode.keys}
    assert keys == EPISODE_KEYS
    for key, value in zip(episode.keys, episode.values):
        assert _refers_to_config(value, _const(key), names), f'episode[{_const(key)!r}] is not its launch argument'
    for exe, call in _nodes(tree).items():
        params = _kw(call, 'parameters')
        assert isinstance(params, ast.List) and len(params.elts) >= 2, exe
        assert _refers_to_config(params.elts[0], 'params_file', names), f'{exe}: the params file comes first'
        assert isinstance(params.elts[1], ast.Name) and params.elts[1].id == 'episode', exe
        assert _refers_to_config(_kw(call, 'respawn'), 'respawn', names), f'{exe}: respawn is the launch argument'


def test_node_specific_parameters_match_run_graph():
    tree = _tree()
    names = _assignments(tree)
    nodes = _nodes(tree)

    def extra(exe: str) -> dict[str, ast.AST]:
        out = {}
        for d in _kw(nodes[exe], 'parameters').elts[2:]:
            if isinstance(d, ast.Name):  # a dict built from the sensor's settings (see below)
                out[d.id] = names[d.id]
                continue
            assert isinstance(d, ast.Dict), exe
            out |= {_const(k): v for k, v in zip(d.keys, d.values)}
        return out

    text = LAUNCHER.read_text()
    assert re.search(r'GRASP_P=\(-p "workcell:=\$SCENE"\)', text)
    assert re.search(r'GRASP_P\+=\("\$\{SENSOR_GRASP_P\[@\]\}"\)', text)
    assert 'from avplug_msgs_py.sensor_spec import NOISY_SENSOR_GRASP_PARAMS' in text
    assert re.search(r'if \[ "\$SENSING" = realistic \]; then\n  capture SENSOR_GRASP_TEXT ', text)
    assert re.search(r'node_argv avplug_nodes suction_grasp_planner "\$\{GRASP_P\[@\]\}"', text)
    assert set(extra('suction_grasp_planner')) == {'workcell', 'sensor_grasp'}
    assert _refers_to_config(extra('suction_grasp_planner')['workcell'], 'scene', names)
    # the sensor's settings: each NOISY_SENSOR_GRASP_PARAMS value with sensing:=realistic, else 0 (run_graph.sh
    # omits them then)
    comp = extra('suction_grasp_planner')['sensor_grasp']
    assert isinstance(comp, ast.DictComp) and 'NOISY_SENSOR_GRASP_PARAMS.items()' in ast.unparse(comp.generators[0])
    expr = comp.value.args[0]
    assert _func_name(expr) == 'PythonExpression'
    assert any(_is_launch_config(p, 'sensing') for p in expr.args[0].elts)
    assert "== 'realistic' else 0" in ast.unparse(expr)
    assert re.search(r'node_argv sim_bridge sim_bridge -p "sensing:=\$SENSING" -p "arm_mode:=\$ARM"', text)
    assert set(extra('sim_bridge')) == {'sensing', 'arm_mode'}
    assert _refers_to_config(extra('sim_bridge')['sensing'], 'sensing', names)
    assert _refers_to_config(extra('sim_bridge')['arm_mode'], 'arm', names)
    assert re.search(r'node_argv avplug_nodes avplug_live -p "port:=\$LIVE_PORT"', text)
    assert set(extra('avplug_live')) == {'port'}
    assert _refers_to_config(extra('avplug_live')['port'], 'live_port', names)
    assert set(extra('arm_executive')) == {'result_path'}
    # the view planner's graspability gain gets the same sensor settings as the grasp planner, in both launchers
    assert re.search(r'node_argv avplug_nodes view_planner "\$\{SENSOR_GRASP_P\[@\]\}"', text)
    assert set(extra('view_planner')) == {'sensor_grasp'}
    for exe in ('octree_mapper', 'target_detector'):
        assert extra(exe) == {}, exe
    # the live view only with live:=true, the recorder only with bag:=true
    cond = _kw(nodes['avplug_live'], 'condition')
    assert isinstance(cond, ast.Call) and _func_name(cond) == 'IfCondition' and _is_launch_config(cond.args[0], 'live')
    (bag,) = _calls(tree, 'ExecuteProcess')
    cond = _kw(bag, 'condition')
    assert isinstance(cond, ast.Call) and _func_name(cond) == 'IfCondition' and _is_launch_config(cond.args[0], 'bag')
    cmd = _kw(bag, 'cmd')
    assert [c.value for c in cmd.elts if isinstance(c, ast.Constant)] == ['record', '--out']


def test_launch_arguments_and_defaults_match_run_graph():
    tree = _tree()
    args = _launch_arguments(tree)
    for name in ('scene', 'tier', 'seed', 'policy', 'target', 'sensing', 'arm', 'params_file', 'use_sim_time',
                 'respawn', 'live', 'live_port'):
        assert name in args, f'launch argument {name} not declared'
    defaults = _run_graph_defaults()
    for name, value in defaults.items():
        assert _const(_kw(args[name], 'default_value')) == value, name
    for name in ('use_sim_time', 'respawn', 'live'):
        assert _const(_kw(args[name], 'default_value')) == 'false', name
    for name, var in (('scene', 'SCENE'), ('tier', 'TIER'), ('policy', 'POLICY'), ('target', 'TARGET'),
                      ('sensing', 'SENSING'), ('arm', 'ARM')):
        choices = _kw(args[name], 'choices')
        assert [_const(c) for c in choices.elts] == _run_graph_choices(var), name
    # params_file defaults to the installed share/avplug_nodes/config/avplug.yaml (as run_graph.sh --mode ros2)
    default = _kw(args['params_file'], 'default_value')
    default = _assignments(tree).get(default.id) if isinstance(default, ast.Name) else default
    assert isinstance(default, ast.Call) and _func_name(default) == 'join'
    share = default.args[0]
    assert _func_name(share) == 'get_package_share_directory' and _const(share.args[0]) == 'avplug_nodes'
    assert [_const(a) for a in default.args[1:]] == ['config', PARAMS_SRC.name]
    assert 'share/avplug_nodes/config/avplug.yaml' in LAUNCHER.read_text()


def test_fastdds_profile_and_rmw_are_set_unless_already_set():
    tree = _tree()
    sets = {_const(c.args[0]): c.args[1] for c in _calls(tree, 'SetEnvironmentVariable')}
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'RMW_IMPLEMENTATION'):
        assert var in sets, var
        value = sets[var]  # EnvironmentVariable(var, default_value=...): the user's value wins
        assert isinstance(value, ast.Call) and _func_name(value) == 'EnvironmentVariable', var
        assert _const(value.args[0]) == var and _kw(value, 'default_value') is not None, var
    # the profile is looked up where avplug_msgs_py installs it (the path run_graph.sh --mode ros2 uses)
    src = LAUNCH_FILE.read_text()
    assert "get_package_share_directory('avplug_msgs_py'), 'config', 'fastdds_large_data.xml'" in src
    assert 'share/avplug_msgs_py/config/fastdds_large_data.xml' in LAUNCHER.read_text()
    assert 'rmw_fastrtps_cpp' in src


def test_the_episode_end_shuts_the_launch_down():
    tree = _tree()
    handlers = _calls(tree, 'OnProcessExit')
    targets = {_kw(h, 'target_action').id for h in handlers if isinstance(_kw(h, 'target_action'), ast.Name)}
    assert 'arm_executive' in targets
    assert _calls(tree, 'Shutdown')


def _data_files(package: str) -> dict[str, list[str]]:
    """setup.py's data_files, evaluated (string constants, the module's string variables, +)."""
    tree = ast.parse((ROOT / package / 'setup.py').read_text())
    strings = {n.targets[0].id: n.value.value for n in tree.body if isinstance(n, ast.Assign)
               and isinstance(n.targets[0], ast.Name) and isinstance(n.value, ast.Constant)}

    def ev(node) -> str:
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name):
            return strings[node.id]
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
            return ev(node.left) + ev(node.right)
        raise AssertionError(f'cannot evaluate {ast.dump(node)}')

    (setup_call,) = [c for c in _calls(tree, 'setup')]
    out: dict[str, list[str]] = {}
    for entry in _kw(setup_call, 'data_files').elts:
        dest, files = entry.elts
        out.setdefault(ev(dest), []).extend(ev(f) for f in files.elts)
    return out


@pytest.mark.parametrize('package, dest, src', [
    ('avplug_nodes', 'share/avplug_nodes/launch', 'launch/avplug.launch.py'),
    ('avplug_nodes', 'share/avplug_nodes/config', 'avplug_nodes/config/avplug.yaml'),
    ('avplug_msgs_py', 'share/avplug_msgs_py/config', 'avplug_msgs_py/config/fastdds_large_data.xml'),
])
def test_setup_installs_the_launch_file_params_and_profile(package, dest, src):
    assert (ROOT / package / src).is_file(), src
    assert src in _data_files(package).get(dest, []), f'{package}/setup.py does not install {src} to {dest}'


def test_the_files_the_launch_file_names_exist_in_the_source_tree():
    assert LAUNCH_FILE.is_file() and PARAMS_SRC.is_file() and PROFILE_SRC.is_file()
