"""3D replay of a joint trajectory: one self-contained HTML page with Meshcat's viewer.

The arm follows the recorded positions `q` with the URDF's visual meshes; the reference
`q_ref` moves alongside as a translucent orange ghost of the same meshes, and the paths of the
end effector (the origin of the last link's frame) are drawn as a blue tube (actual) and a
thinner orange one (reference). The animation starts when the page loads, plays once and
holds the final pose; Meshcat's "Open Controls" > Animations panel replays it and scrubs
through time, and `replay.html#t=1.5` opens the page paused at 1.5 s. Without usable meshes
(a mesh file missing or unreadable, or a URDF with no visual) the arm is drawn as a skeleton:
spheres at the joints, cylinders between them.

The scene is built with Pinocchio's `MeshcatVisualizer` and meshcat's own commands, but the
commands are recorded in this process rather than sent to the zmq/tornado server that
`meshcat.Visualizer()` starts as a subprocess: no process is started, no port is opened and
nothing can be left running. The page is what meshcat's static export
(`Visualizer.static_html`) writes, the bundle `meshcat/viewer/dist/main.min.js` inlined and the
scene as msgpack commands, except that the commands are applied in order and synchronously.

As a script:
    python replay.py --urdf PATH --csv track.csv --joints j1,j2,... [--lock name=value,...]
                     --out replay.html [--title TEXT]
where track.csv is `recede track`'s log (columns `t`, `q_<joint>` and, if present,
`q_ref_<joint>`).
"""

import argparse
import base64
import csv
import html
import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin

with warnings.catch_warnings():
    # pinocchio.visualize imports meshcat, whose server module uses a deprecated pyzmq API.
    warnings.simplefilter("ignore", DeprecationWarning)
    from pinocchio.visualize import MeshcatVisualizer, meshcat_visualizer

# Keyframes per second of animation at most: the viewer interpolates between them, and a
# 1 kHz log would otherwise make the page grow with no visible gain.
MAX_FRAME_RATE = 50.0
# Points of each end-effector path at most, per second of motion and in all.
MAX_PATH_RATE = 100.0
MAX_PATH_POINTS = 3000

ACTUAL_COLOR = 0x1F77B4  # blue: the motion
REFERENCE_COLOR = 0xF28E2B  # orange: the reference (ghost and path)
GHOST_OPACITY = 0.35
SKELETON_COLOR = 0x59606B
FLOOR_COLOR = 0xB4BAC4
BACKGROUND_RGB = [0.93, 0.94, 0.96]  # the viewer takes colours in [0, 1]
# Tube radii of the end-effector paths, as fractions of the scene's size; the reference's is
# thinner so that it shows where the motion leaves it instead of flickering where they meet.
ACTUAL_PATH_RADIUS = 0.007
REFERENCE_PATH_RADIUS = 0.0045
# Direction from the scene's centre to the camera: in front of the arm (+x), to its left (+y)
# and above.
CAMERA_DIRECTION = np.array([1.0, 0.7, 0.7])
CAMERA_FOV_DEG = 75.0  # the vertical field of view of Meshcat's default camera
CAMERA_MARGIN = 1.1
MIN_ASPECT_RATIO = 4.0 / 3.0  # the view is framed for windows at least this wide

INSTALL_HINT = "run `make venv` (it installs python/requirements.txt into .venv)"


def write_replay_html(urdf, joint_names, locked, times, q, q_ref, out, title=""):
    """Writes the replay page of the motion `q` (and the reference `q_ref`) of the arm of
    `urdf` to `out`.

    `joint_names` are the moving joints, in the order of the columns of `q` and `q_ref` (one
    coordinate each: revolute, continuous or prismatic, in rad or m). The other joints are
    held at their value in `locked` (name -> position), or else at their neutral position.
    `times` [s] are increasing; `q[k]` and `q_ref[k]` are the positions at `times[k]`;
    `q_ref` may be None.

    Returns {"bytes": size of the page, "frames": keyframes of the animation, "meshes": whether
    the URDF's visuals are drawn (False: the skeleton), "duration": seconds, "frame_rate":
    keyframes per second, "reference": whether the reference is drawn}.
    Raises ValueError for bad inputs, RuntimeError when meshcat is missing.
    """
    meshcat, umsgpack = _import_meshcat()
    urdf_path = Path(urdf).expanduser()
    if not urdf_path.is_file():
        raise ValueError(f"URDF file not found: {urdf} (pass the path of a .urdf file)")
    urdf_path = urdf_path.resolve()
    try:
        model = pin.buildModelFromUrdf(str(urdf_path))
    except Exception as error:
        raise ValueError(f"cannot read the URDF {urdf_path}: {error}") from None

    layout = _JointLayout(model, list(joint_names), dict(locked or {}))
    times, q, q_ref = _checked_samples(times, q, q_ref, layout.names)
    frames, frame_rate = _keyframes(times)
    path_samples = _path_samples(times)
    end_frame = _end_effector_frame(model, layout.moving_ids)

    # The arm along `q`, and the ghost of the reference along `q_ref`.
    motions = {"robot": [layout.full(row) for row in q]}
    if q_ref is not None:
        motions["reference"] = [layout.full(row) for row in q_ref]
    visual_model, why_not = _visual_model(model, urdf_path)
    points = _extent(model, visual_model, end_frame, motions.values())
    # The tubes and the skeleton are drawn in proportion to the size of the scene.
    scene_size = max(float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))), 0.2)

    recorder = _CommandRecorder(umsgpack)
    root = meshcat.Visualizer(window=recorder)["replay"]
    _set_up_view(root, meshcat, points)

    arms = []
    if visual_model is not None:
        arms, why_not = _mesh_arms(root, recorder, model, visual_model, motions)
    meshes = bool(arms)
    if not meshes:
        print(f"warning: {why_not}; drawing the arm as a skeleton", file=sys.stderr)
        arms = _skeleton_arms(root, meshcat, model, end_frame, scene_size, motions)

    path_styles = {
        "robot": (ACTUAL_COLOR, ACTUAL_PATH_RADIUS),
        "reference": (REFERENCE_COLOR, REFERENCE_PATH_RADIUS),
    }
    for name, configurations in motions.items():
        color, radius = path_styles[name]
        path = _frame_path(model, end_frame, [configurations[k] for k in path_samples])
        _add_tube(root[f"paths/{name}"], meshcat, path, radius * scene_size, color)

    animation = meshcat.animation.Animation(default_framerate=frame_rate)
    for arm in arms:
        previous = {}
        for k in frames:
            key = (times[k] - times[0]) * frame_rate  # in frames: the clip's time unit
            with animation.at_frame(root, key) as frame:
                for node, placement in arm.placements(arm.configurations[k]):
                    quaternion = pin.Quaternion(placement.rotation).coeffs()  # x, y, z, w
                    # The sign that keeps the interpolation on the short way round.
                    if node in previous and quaternion.dot(previous[node]) < 0:
                        quaternion = -quaternion
                    previous[node] = quaternion
                    frame[node].set_property("position", "vector3",
                                             placement.translation.tolist())
                    frame[node].set_property("quaternion", "quaternion", quaternion.tolist())
    # repetitions=1: the clip plays once, then the viewer holds its last keyframe.
    root.set_animation(animation, play=True, repetitions=1)

    out_path = Path(out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(_page(meshcat, recorder.commands, title, q_ref is not None),
                        encoding="utf-8")
    return {
        "bytes": out_path.stat().st_size,
        "frames": len(frames),
        "meshes": meshes,
        "duration": float(times[-1] - times[0]),
        "frame_rate": round(frame_rate, 6),
        "reference": q_ref is not None,
    }


def _import_meshcat():
    try:
        import meshcat
        import meshcat.animation
        import meshcat.geometry
        import umsgpack
    except ImportError as error:
        raise RuntimeError(
            f"meshcat is not installed in the venv ({error}): {INSTALL_HINT}"
        ) from None
    return meshcat, umsgpack


class _CommandRecorder:
    """Takes the place of meshcat's `ViewerWindow`: keeps each command, packed as the server
    would receive it, in the order they were given."""

    def __init__(self, umsgpack):
        self._umsgpack = umsgpack
        self.commands = []
        self.objects = set()  # paths given an object

    def send(self, command):
        data = command.lower()
        if data["type"] == "set_object":
            self.objects.add(data["path"])
        self.commands.append(self._umsgpack.packb(data))


class _JointLayout:
    """Where the moving joints sit in the URDF model's configuration vector, and the positions
    of the others."""

    def __init__(self, model, names, locked):
        if not names:
            raise ValueError("no joint names: pass the moving joints, e.g. --joints j1,j2")
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"joint names given twice: {', '.join(duplicates)}")
        self._one_dof = [
            model.names[j] for j in range(1, model.njoints) if model.joints[j].nv == 1
        ]
        self.names = names
        self.moving_ids = [self._joint_id(model, n, "moving") for n in names]
        self._neutral = pin.neutral(model)
        for name, value in locked.items():
            if name in names:
                raise ValueError(f"joint {name!r} is both moving and locked: drop it from one")
            try:
                value = float(value)
            except (TypeError, ValueError):
                value = math.nan
            if not math.isfinite(value):
                raise ValueError(f"locked joint {name!r} needs a finite position, got "
                                 f"{locked[name]!r}")
            joint = model.joints[self._joint_id(model, name, "locked")]
            self._set(joint, self._neutral, value)
        self._joints = [model.joints[j] for j in self.moving_ids]

    def _joint_id(self, model, name, role):
        if not model.existJointName(name):
            raise ValueError(
                f"unknown {role} joint {name!r}: the URDF's joints of one coordinate are "
                f"{', '.join(self._one_dof) or 'none'}"
            )
        jid = model.getJointId(name)
        joint = model.joints[jid]
        if joint.nv != 1 or joint.nq not in (1, 2):
            raise ValueError(
                f"joint {name!r} ({joint.shortname()}) has {joint.nv} degrees of freedom: only "
                f"revolute, continuous and prismatic joints can be {role}"
            )
        return jid

    @staticmethod
    def _set(joint, configuration, value):
        if joint.nq == 2:  # continuous joint: (cos, sin) of the angle
            configuration[joint.idx_q] = math.cos(value)
            configuration[joint.idx_q + 1] = math.sin(value)
        else:
            configuration[joint.idx_q] = value

    def full(self, row):
        """The model's configuration with the moving joints at `row`."""
        configuration = self._neutral.copy()
        for joint, value in zip(self._joints, row):
            self._set(joint, configuration, value)
        return configuration


def _checked_samples(times, q, q_ref, names):
    times = _float_array(times, "times")
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"times must be a non-empty list of numbers (got shape {times.shape})")
    if not np.all(np.isfinite(times)):
        k = int(np.argmax(~np.isfinite(times)))
        raise ValueError(f"times[{k}] is {times[k]}: not finite")
    if times.size > 1 and not np.all(np.diff(times) > 0):
        k = int(np.argmax(np.diff(times) <= 0))
        raise ValueError(
            f"times must increase: times[{k + 1}] = {times[k + 1]} follows times[{k}] = {times[k]}"
        )

    def matrix(values, what):
        try:
            rows = [list(row) for row in values]
        except TypeError:
            raise ValueError(
                f"{what} must be a list of rows, one per sample time, of one value per joint"
            ) from None
        if len(rows) != times.size:
            raise ValueError(
                f"{what} has {len(rows)} rows for {times.size} sample times: pass one row per time"
            )
        for k, row in enumerate(rows):
            if len(row) != len(names):
                raise ValueError(
                    f"{what}[{k}] has {len(row)} values for {len(names)} joints: pass one per "
                    f"joint of joint_names ({', '.join(names)})"
                )
        array = _float_array(rows, what)
        if not np.all(np.isfinite(array)):
            k, j = np.argwhere(~np.isfinite(array))[0]
            raise ValueError(f"{what}[{k}][{j}] ({names[j]}) is {array[k, j]}: not finite")
        return array

    q = matrix(q, "q")
    q_ref = matrix(q_ref, "q_ref") if q_ref is not None else None
    return times, q, q_ref


def _float_array(values, what):
    try:
        return np.asarray(values, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{what} must hold numbers only: {error}") from None


def _keyframes(times):
    """Indices of the samples that become keyframes, and the keyframe rate [1/s]."""
    if times.size == 1:
        return [0], 30.0
    step = float(np.median(np.diff(times)))
    stride = _stride(step, MAX_FRAME_RATE)
    return _every(times.size, stride), 1.0 / (stride * step)


def _path_samples(times):
    """Indices of the samples the end-effector paths go through."""
    if times.size == 1:
        return [0]
    stride = max(_stride(float(np.median(np.diff(times))), MAX_PATH_RATE),
                 math.ceil(times.size / MAX_PATH_POINTS))
    return _every(times.size, stride)


def _stride(step, max_rate):
    """The smallest stride through samples `step` apart that stays under `max_rate` [1/s]."""
    return max(1, math.ceil(1.0 / (max_rate * step) - 1e-9))


def _every(count, stride):
    """Every `stride`-th index of `count`, and the last one."""
    indices = list(range(0, count, stride))
    if indices[-1] != count - 1:
        indices.append(count - 1)
    return indices


def _end_effector_frame(model, moving_ids):
    """The last link of the chain: the deepest moving joint's most distal body frame."""
    last = max(moving_ids, key=lambda j: (len(model.supports[j]), j))
    bodies = [
        i for i, frame in enumerate(model.frames)
        if frame.type == pin.FrameType.BODY and frame.parentJoint == last
    ]
    return bodies[-1] if bodies else model.getFrameId(model.names[last])


def _frame_path(model, frame_id, configurations):
    data = model.createData()
    points = []
    for configuration in configurations:
        pin.framesForwardKinematics(model, data, configuration)
        points.append(data.oMf[frame_id].translation.copy())
    return np.array(points)


def _extent(model, visual_model, end_frame, motions):
    """Points that the whole motion stays among: the joints, the end effector and the
    corners of the visuals' bounding boxes, along every motion."""
    data = model.createData()
    visual_data = visual_model.createData() if visual_model is not None else None
    boxes = [_local_box(g.geometry) for g in visual_model.geometryObjects] if visual_model else []
    points = []
    for configurations in motions:
        for k in _every(len(configurations), max(1, len(configurations) // 200)):
            pin.framesForwardKinematics(model, data, configurations[k])
            points.extend(m.translation.copy() for m in data.oMi)
            points.append(data.oMf[end_frame].translation.copy())
            if visual_data is None:
                continue
            pin.updateGeometryPlacements(model, data, visual_model, visual_data)
            for placement, corners in zip(visual_data.oMg, boxes):
                points.extend(placement.act(corner) for corner in corners)
    return np.array(points)


def _local_box(geometry):
    """The 8 corners of a geometry's bounding box in its own frame (its origin if unknown)."""
    try:
        geometry.computeLocalAABB()
        low, high = np.array(geometry.aabb_local.min_), np.array(geometry.aabb_local.max_)
    except Exception:
        return [np.zeros(3)]
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low <= high)):
        return [np.zeros(3)]
    return [np.where([i & 1, i & 2, i & 4], high, low) for i in range(8)]


def _set_up_view(root, meshcat, points):
    """Centres the scene on `points` as the camera sees them (the orbit controls turn about
    the origin), puts the camera as close as it can be with all of them in view, and lays a
    floor grid under them."""
    back = CAMERA_DIRECTION / np.linalg.norm(CAMERA_DIRECTION)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    axes = np.array([right, up, back])
    across = points @ axes.T  # coordinates along right, up and back
    centre = 0.5 * (across.min(axis=0) + across.max(axis=0)) @ axes
    root.set_transform(meshcat.transformations.translation_matrix(-centre))

    # Meshcat's own 20 m grid and axes dwarf an arm; the floor is sized to the motion.
    root["/Grid"].set_property("visible", False)
    root["/Axes"].set_property("visible", False)
    root["/Background"].set_property("top_color", BACKGROUND_RGB)
    root["/Background"].set_property("bottom_color", BACKGROUND_RGB)
    _add_floor(root["floor"], meshcat, points)

    # A point is in view from distance D when its offsets across the view are within
    # (D - depth) tan(fov / 2), horizontally with the window's aspect ratio.
    relative = (points - centre) @ axes.T
    half_height = math.tan(math.radians(CAMERA_FOV_DEG) / 2.0)
    half_width = half_height * MIN_ASPECT_RATIO
    needed = np.maximum(np.abs(relative[:, 0]) / half_width, np.abs(relative[:, 1]) / half_height)
    distance = max(CAMERA_MARGIN * float(np.max(relative[:, 2] + needed)), 0.2)
    x, y, z = distance * back
    # The camera sits in a frame turned to Three.js's y-up convention: (x, z, -y).
    root["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])


def _add_floor(node, meshcat, points):
    """Grid lines on the plane z = 0 (below the motion if it goes lower) around the motion,
    spaced by a power of ten between a fiftieth and a fifth of its width."""
    mg = meshcat.geometry
    low, high = points.min(axis=0), points.max(axis=0)
    width = max(float(np.max(high[:2] - low[:2])), 0.1)
    spacing = 10.0 ** math.floor(math.log10(width / 5.0))
    ends = []
    for axis in (0, 1):
        start = math.floor((low[axis] - 0.25 * width) / spacing)
        stop = math.ceil((high[axis] + 0.25 * width) / spacing)
        other = 1 - axis
        span = (math.floor((low[other] - 0.25 * width) / spacing) * spacing,
                math.ceil((high[other] + 0.25 * width) / spacing) * spacing)
        for i in range(start, stop + 1):
            for value in span:
                end = [0.0, 0.0, min(0.0, float(low[2]))]
                end[axis], end[other] = i * spacing, value
                ends.append(end)
    geometry = mg.PointsGeometry(np.array(ends, dtype=np.float32).T)
    node.set_object(mg.LineSegments(geometry, mg.LineBasicMaterial(color=FLOOR_COLOR)))


def _visual_model(model, urdf_path):
    """The URDF's visual geometry, or (None, why not)."""
    # Any ancestor of the URDF may be the root of `package://` paths
    # (robots/panda_description/urdf/panda.urdf: robots/ holds panda_description/).
    package_dirs = [str(p) for p in urdf_path.parents]
    try:
        visual = pin.buildGeomFromUrdf(
            model, str(urdf_path), pin.GeometryType.VISUAL, package_dirs=package_dirs
        )
    except Exception as error:
        return None, f"cannot load the visual meshes of {urdf_path}: {error}"
    if visual.ngeoms == 0:
        return None, f"{urdf_path} has no <visual> geometry"
    return visual, None


class _Arm:
    """An arm in the scene moving along `configurations`: `placements(q)` gives the pose of
    each of its nodes."""

    def __init__(self, model, configurations, nodes, placements_of):
        self.configurations = configurations
        self._model = model
        self._data = model.createData()
        self._nodes = nodes  # paths below the scene's root
        self._placements_of = placements_of  # data after forward kinematics -> node poses

    def placements(self, configuration):
        pin.forwardKinematics(self._model, self._data, configuration)
        return zip(self._nodes, self._placements_of(self._data))


class _GhostVisualizer(MeshcatVisualizer):
    """Draws the meshes as the triangles Pinocchio loaded, so that the translucent colour
    applies: the viewer ignores the material given with a Collada file."""

    def loadMeshFromFile(self, geometry_object):
        coal = getattr(meshcat_visualizer, "coal", None)
        load_mesh = getattr(meshcat_visualizer, "loadMesh", None)
        if coal is not None and load_mesh is not None and isinstance(
            geometry_object.geometry, coal.BVHModelBase
        ):
            return load_mesh(geometry_object.geometry)
        return super().loadMeshFromFile(geometry_object)


def _mesh_arms(root, recorder, model, visual_model, motions):
    """The arms of `motions` (node name -> configurations) drawn with the URDF's visuals, the
    reference as a translucent ghost: ([arms], None), or ([], why not) when a visual did not
    load."""
    ghost_rgba = [*_rgb(REFERENCE_COLOR), GHOST_OPACITY]
    start = len(recorder.commands)
    arms = []
    for name, configurations in motions.items():
        ghost = name == "reference"
        visualizer_class = _GhostVisualizer if ghost else MeshcatVisualizer
        viz = visualizer_class(model, None, visual_model, visual_data=visual_model.createData())
        viz.initViewer(viewer=root)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            viz.loadViewerModel(rootNodeName=name, visual_color=ghost_rgba if ghost else None)
        nodes = [viz.getViewerNodeName(g, pin.GeometryType.VISUAL)
                 for g in visual_model.geometryObjects]
        missing = [n for n in nodes if root[n].path.lower() not in recorder.objects]
        if missing:
            del recorder.commands[start:]
            reasons = "; ".join(str(w.message).replace("\n", " ") for w in caught)
            return [], f"meshes not drawn ({', '.join(missing)}): {reasons or 'unsupported'}"
        viz.display(configurations[0])

        def geometry_placements(data, visual_data=viz.visual_data):
            pin.updateGeometryPlacements(model, data, visual_model, visual_data)
            return visual_data.oMg

        arms.append(_Arm(model, configurations, nodes, geometry_placements))
    return arms, None


def _skeleton_arms(root, meshcat, model, end_frame, scene_size, motions):
    """The arms of `motions` (node name -> configurations), the reference as a ghost, drawn
    as spheres at the joints and cylinders from each joint to its children and to the end
    effector."""
    mg = meshcat.geometry
    joint_radius = 0.02 * scene_size
    link_radius = 0.5 * joint_radius
    children = {j: [] for j in range(model.njoints)}
    for j in range(1, model.njoints):
        children[model.parents[j]].append(j)
    end = model.frames[end_frame]
    materials = {
        "robot": mg.MeshPhongMaterial(color=SKELETON_COLOR),
        "reference": mg.MeshPhongMaterial(color=REFERENCE_COLOR, transparent=True,
                                          opacity=GHOST_OPACITY),
    }
    arms = []
    for name, configurations in motions.items():
        material = materials[name]
        nodes = []
        # The ghost leaves out the segments fixed to the ground: the arm's are in their place.
        joints = range(0 if name == "robot" else 1, model.njoints)
        for j in joints:
            node_path = f"{name}/skeleton/{j:02d}_{model.names[j].replace('/', '_')}"
            node = root[node_path]
            if j > 0:
                node["joint"].set_object(mg.Sphere(joint_radius), material)
            ends = [model.jointPlacements[c].translation for c in children[j]]
            if end.parentJoint == j:
                ends.append(end.placement.translation)
            for i, tip in enumerate(ends):
                length = float(np.linalg.norm(tip))
                if length > 1e-6:
                    link = node[f"link_{i}"]
                    link.set_object(mg.Cylinder(length, link_radius), material)
                    link.set_transform(_segment_transform(tip, length))
            nodes.append(node_path)
        arm = _Arm(model, configurations, nodes,
                   lambda data, joints=joints: [data.oMi[j] for j in joints])
        for path, placement in arm.placements(configurations[0]):
            root[path].set_transform(placement.homogeneous)
        arms.append(arm)
    return arms


def _segment_transform(tip, length):
    """Places Three.js's cylinder (centred, along y) from the origin to `tip`."""
    transform = np.eye(4)
    rotation = pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), tip / length)
    transform[:3, :3] = rotation.matrix()
    transform[:3, 3] = 0.5 * tip
    return transform


def _add_tube(node, meshcat, points, radius, color):
    """The polyline `points` as a tube: WebGL draws lines one pixel wide whatever their width."""
    mg = meshcat.geometry
    keep = [0]
    for i in range(1, len(points)):
        if np.linalg.norm(points[i] - points[keep[-1]]) > 1e-3 * radius:
            keep.append(i)
    if len(keep) < 2:
        return  # the end effector did not move
    vertices, faces = _tube(points[keep], radius)
    node.set_object(mg.TriangularMeshGeometry(vertices, faces),
                    mg.MeshLambertMaterial(color=color))


def _tube(points, radius, sides=8):
    """Vertices and triangles of a tube of `radius` along the polyline `points`."""
    segments = np.diff(points, axis=0)
    segments /= np.linalg.norm(segments, axis=1, keepdims=True)
    # At a point, the mean of the directions in and out; where the path turns back, out.
    tangents = np.concatenate([segments[:1], segments[:-1] + segments[1:], segments[-1:]])
    turns = np.linalg.norm(tangents, axis=1) < 1e-6
    tangents[turns] = segments[np.minimum(np.flatnonzero(turns), len(segments) - 1)]
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    angles = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    # Each ring's normal is the previous one with its part along the new tangent removed,
    # so the tube does not twist.
    normal = np.zeros(3)
    rings = []
    for point, tangent in zip(points, tangents):
        normal = normal - normal.dot(tangent) * tangent
        for fallback in ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]):
            if np.linalg.norm(normal) > 1e-6:
                break
            normal = np.cross(tangent, fallback)
        normal /= np.linalg.norm(normal)
        binormal = np.cross(tangent, normal)
        rings.append(point + radius * (np.outer(np.cos(angles), normal)
                                       + np.outer(np.sin(angles), binormal)))
    faces = []
    for i in range(len(points) - 1):
        for s in range(sides):
            a, b = i * sides + s, i * sides + (s + 1) % sides
            faces.extend(([a, b, b + sides], [a, b + sides, a + sides]))
    return np.concatenate(rings), np.array(faces)


def _rgb(color):
    return [((color >> shift) & 0xFF) / 255.0 for shift in (16, 8, 0)]


def _page(meshcat, commands, title, with_reference):
    bundle = Path(meshcat.viewer_assets_path()) / "dist" / "main.min.js"
    script = bundle.read_text(encoding="utf-8")
    scene = ",\n".join(json.dumps(base64.b64encode(c).decode("ascii")) for c in commands)
    heading = html.escape(title or "recede replay")
    legend = _legend_row(ACTUAL_COLOR, "actual: arm and end-effector path")
    if with_reference:
        legend += _legend_row(REFERENCE_COLOR, "reference: ghost and end-effector path")
    return f"""<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{heading}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#legend {{ position: absolute; top: 8px; left: 8px; padding: 6px 10px; font: 13px sans-serif;
  color: #222; background: rgba(255, 255, 255, 0.8); border-radius: 4px; pointer-events: none; }}
#legend b {{ display: block; margin-bottom: 4px; }}
#legend span {{ display: inline-block; width: 12px; height: 12px; margin-right: 6px;
  vertical-align: middle; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="legend"><b>{heading}</b>{legend}</div>
<script>
{script}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var scene = [
{scene}
];
for (const command of scene) {{
  const text = atob(command);
  const bytes = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
  viewer.handle_command_bytearray(bytes);
}}
// `#t=SECONDS` at the end of the address opens the replay paused at that time.
var start = /(?:^#|&)t=([0-9.]+)/.exec(location.hash);
if (start) {{
  viewer.animator.pause();
  viewer.animator.seek(parseFloat(start[1]));
  viewer.animator.display_progress(parseFloat(start[1]));
}}
</script>
</body>
</html>
"""


def _legend_row(color, text):
    return f'<div><span style="background:#{color:06x}"></span>{html.escape(text)}</div>'


def read_track_csv(path, joint_names):
    """(times, q, q_ref or None) from `recede track`'s track.csv."""
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    if not rows:
        raise ValueError(f"{path} is empty")
    header, body = rows[0], [row for row in rows[1:] if row]
    column = {name: i for i, name in enumerate(header)}
    missing = [c for c in ["t", *(f"q_{n}" for n in joint_names)] if c not in column]
    if missing:
        raise ValueError(
            f"{path} has no column {', '.join(missing)} (check --joints; its columns start "
            f"with {', '.join(header[:6])})"
        )
    with_reference = all(f"q_ref_{n}" in column for n in joint_names)

    def numbers(names):
        try:
            return [[float(row[column[n]]) for n in names] for row in body]
        except (IndexError, ValueError) as error:
            raise ValueError(f"{path}: a row is short or not numeric ({error})") from None

    times = [t for (t,) in numbers(["t"])]
    q = numbers([f"q_{n}" for n in joint_names])
    q_ref = numbers([f"q_ref_{n}" for n in joint_names]) if with_reference else None
    return times, q, q_ref


def _parse_lock(text):
    locked = {}
    for item in filter(None, (s.strip() for s in (text or "").split(","))):
        name, sep, value = item.partition("=")
        try:
            if not (sep and name.strip()):
                raise ValueError
            locked[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--lock {item!r}: expected name=value, e.g. finger_joint=0") from None
    return locked


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--urdf", required=True, help="the robot's URDF file")
    parser.add_argument("--csv", required=True, help="track.csv of `recede track`")
    parser.add_argument("--joints", required=True, help="moving joints, comma-separated")
    parser.add_argument("--lock", default="", help="held joints: name=value,...")
    parser.add_argument("--out", required=True, help="the HTML page to write")
    parser.add_argument("--title", default="", help="heading of the page")
    args = parser.parse_args(argv)
    try:
        joints = [j.strip() for j in args.joints.split(",") if j.strip()]
        times, q, q_ref = read_track_csv(args.csv, joints)
        result = write_replay_html(args.urdf, joints, _parse_lock(args.lock), times, q, q_ref,
                                   args.out, args.title or Path(args.csv).resolve().parent.name)
    except (ValueError, RuntimeError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
