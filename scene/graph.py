"""The scene graph: nodes with local 4×4 poses, parent/children, cached world poses.

Pure numpy, no GL.  A ``Node`` holds its pose relative to its parent
(``T_parent_node``, metres) and at most one of each attachment kind (mesh,
light, camera, see ``scene.components``).  World poses (``T_world_node``, lab
world W: right-handed, Z up, metres) are computed on demand by walking the
parent chain and cached; changing a node's pose through ``set_pose`` (the only
way in) invalidates the cache of that node and its whole subtree.  The
renderer uploads meshes and caches GPU objects per context; nothing here
touches the GPU.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from scene.components import Camera, Light, Mesh
from tracking.errors import FormatError


def _as_pose(pose: np.ndarray | None, what: str) -> np.ndarray:
    if pose is None:
        return np.eye(4)
    p = np.array(pose, dtype=np.float64)
    if p.shape != (4, 4) or not np.isfinite(p).all():
        raise FormatError(f"{what} must be a finite 4x4 matrix, got shape {p.shape}")
    return p


class Node:
    """One node of the scene tree.

    name : str — unique within a Scene (used for lookup)
    pose : (4, 4) float — ``T_parent_node``, metres (identity when None)
    mesh, light, camera : optional attachments
    visible : bool — hidden nodes (and their subtrees) are not drawn
    """

    def __init__(self, name: str, pose: np.ndarray | None = None, *, mesh: Mesh | None = None,
                 light: Light | None = None, camera: Camera | None = None, visible: bool = True) -> None:
        self.name = name
        self._pose = _as_pose(pose, f"pose of node {name!r}")
        self._pose.setflags(write=False)
        self._world: np.ndarray | None = None
        self._parent: Node | None = None
        self._children: list[Node] = []
        self._scene: Scene | None = None
        self._mesh = mesh
        self.light = light
        self.camera = camera
        self._visible = visible

    @property
    def mesh(self) -> Mesh | None:
        return self._mesh

    @mesh.setter
    def mesh(self, mesh: Mesh | None) -> None:
        self._mesh = mesh
        if self._scene is not None:
            self._scene._changed(structure=True)

    @property
    def visible(self) -> bool:
        """Hidden nodes and their subtrees are not drawn."""
        return self._visible

    @visible.setter
    def visible(self, value: bool) -> None:
        value = bool(value)
        if value != self._visible:
            self._visible = value
            if self._scene is not None:
                self._scene._set_hidden(self, not value)

    # -- pose -------------------------------------------------------------------------------------------
    @property
    def pose(self) -> np.ndarray:
        """(4, 4) float — ``T_parent_node`` (read-only view; change it with ``set_pose``)."""
        return self._pose

    def set_pose(self, pose: np.ndarray) -> None:
        """Replace ``T_parent_node`` and invalidate the cached world poses of this subtree."""
        p = _as_pose(pose, f"pose of node {self.name!r}")
        p.setflags(write=False)
        self._pose = p
        self._invalidate()

    def set_translation(self, xyz: np.ndarray) -> None:
        """Move the node (parent frame, metres), keeping its rotation."""
        p = self._pose.copy()
        p[:3, 3] = np.asarray(xyz, dtype=np.float64).reshape(3)
        self.set_pose(p)

    def _invalidate(self) -> None:
        stack = [self]
        while stack:
            n = stack.pop()
            if n._world is None and n is not self:
                continue  # its subtree is already invalid
            n._world = None
            stack.extend(n._children)

    @property
    def world_pose(self) -> np.ndarray:
        """(4, 4) float — ``T_world_node``, metres (cached until a pose above changes)."""
        if self._world is None:
            w = np.array(self._pose) if self._parent is None else self._parent.world_pose @ self._pose  # a new array either way
            w.setflags(write=False)
            self._world = w
        return self._world

    # -- tree -------------------------------------------------------------------------------------------
    @property
    def parent(self) -> Node | None:
        return self._parent

    @property
    def children(self) -> tuple[Node, ...]:
        return tuple(self._children)

    def add(self, child: Node) -> Node:
        """Attach ``child`` (which must have no parent) under this node; returns the child."""
        if child._parent is not None:
            raise FormatError(f"node {child.name!r} already has parent {child._parent.name!r}")
        node: Node | None = self
        while node is not None:
            if node is child:
                raise FormatError(f"adding {child.name!r} under {self.name!r} would make a cycle")
            node = node._parent
        if self._scene is not None:
            self._scene._register(child)
            self._scene._changed(structure=True)
        child._parent = self
        self._children.append(child)
        child._invalidate()
        child._world = None
        return child

    def remove(self, child: Node) -> None:
        """Detach ``child`` (and its subtree)."""
        self._children.remove(child)
        child._parent = None
        if self._scene is not None:
            self._scene._unregister(child)
            self._scene._changed(structure=True)
        child._invalidate()
        child._world = None

    def walk(self) -> Iterator[Node]:
        """This node and its descendants, parents before children."""
        stack = [self]
        while stack:
            n = stack.pop()
            yield n
            stack.extend(reversed(n._children))

    def __repr__(self) -> str:
        kinds = [k for k in ("mesh", "light", "camera") if getattr(self, k) is not None]
        return f"Node({self.name!r}, {'+'.join(kinds) or 'group'}, {len(self._children)} children)"


class Scene:
    """A tree of nodes under one root, with named lookup.

    ambient : (3,) float — ambient light colour, linear RGB 0–1
    background : (3,) float — clear colour, linear RGB 0–1
    """

    def __init__(self, name: str = "scene", ambient=(0.25, 0.25, 0.27), background=(0.55, 0.62, 0.70)) -> None:
        self.root = Node("__root__")
        self.root._scene = self
        self.name = name
        self.ambient = np.asarray(ambient, dtype=np.float64)
        self.background = np.asarray(background, dtype=np.float64)
        self._by_name: dict[str, Node] = {"__root__": self.root}
        #: bumped whenever nodes are added, removed, shown or hidden, or a mesh is attached
        self.version = 0
        # the node lists are cached per (tree version, set of hidden nodes): the app hides the operator's overlays
        # for the headset and shows them again every frame, which then costs a dictionary look-up, not a tree walk
        self._structure = 0
        self._hidden: set[int] = set()
        self._lists: dict[tuple, tuple[list[Node], list[Node]]] = {}

    #: Visibility combinations whose node lists are kept (headset / operator modes, a few raw skeletons).
    MAX_CACHED_LISTS = 16

    def _changed(self, structure: bool = False) -> None:
        self.version += 1
        if structure:
            self._structure += 1
            self._lists.clear()

    def _set_hidden(self, node: Node, hidden: bool) -> None:
        (self._hidden.add if hidden else self._hidden.discard)(id(node))
        self._changed()

    def _register(self, node: Node) -> None:
        for n in node.walk():
            if n.name in self._by_name:
                raise FormatError(f"scene {self.name!r} already has a node named {n.name!r}")
        for n in node.walk():
            self._by_name[n.name] = n
            n._scene = self
            if not n._visible:
                self._hidden.add(id(n))

    def _unregister(self, node: Node) -> None:
        for n in node.walk():
            self._by_name.pop(n.name, None)
            n._scene = None
            self._hidden.discard(id(n))

    def add(self, node: Node, parent: Node | str | None = None) -> Node:
        """Attach ``node`` under ``parent`` (a node, a node name, or the root when None)."""
        target = self.root if parent is None else (self[parent] if isinstance(parent, str) else parent)
        return target.add(node)

    def __getitem__(self, name: str) -> Node:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"scene {self.name!r} has no node named {name!r}") from None

    def get(self, name: str) -> Node | None:
        return self._by_name.get(name)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def nodes(self) -> Iterator[Node]:
        """Every node except the root, parents first."""
        it = self.root.walk()
        next(it)
        yield from it

    def visible_nodes(self) -> Iterator[Node]:
        """Nodes whose whole ancestor chain is visible."""
        stack = [c for c in reversed(self.root._children) if c._visible]
        while stack:
            n = stack.pop()
            yield n
            stack.extend(c for c in reversed(n._children) if c._visible)

    def _visible_lists(self) -> tuple[list[Node], list[Node]]:
        """(visible mesh nodes, visible light nodes) for the current tree and visibilities."""
        key = frozenset(self._hidden)
        lists = self._lists.get(key)
        if lists is None:
            visible = list(self.visible_nodes())
            lists = ([n for n in visible if n.mesh is not None], [n for n in visible if n.light is not None])
            if len(self._lists) >= self.MAX_CACHED_LISTS:
                self._lists.clear()
            self._lists[key] = lists
        return lists

    def mesh_nodes(self) -> list[Node]:
        """Visible nodes carrying a mesh, parents first (cached per tree and visibility; a fresh list each call)."""
        return list(self._visible_lists()[0])

    def lights(self) -> list[Node]:
        """Visible nodes carrying a light (cached like ``mesh_nodes``)."""
        return list(self._visible_lists()[1])

    def cameras(self) -> list[Node]:
        return [n for n in self.nodes() if n.camera is not None]

    def bounds(self) -> np.ndarray:
        """(2, 3) float — world-space AABB (min, max) of every visible mesh, metres."""
        boxes = [n.mesh.world_bounds(n.world_pose) for n in self.mesh_nodes()]
        if not boxes:
            return np.zeros((2, 3))
        b = np.stack(boxes)
        return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])
