// What a web viewer shows: play a glTF with three.js (GLTFLoader with MeshoptDecoder, as a web page sets it up,
// + AnimationMixer) and read the world position of every mesh vertex (morph targets and bone transforms applied:
// Mesh.getVertexPosition, which calls SkinnedMesh.applyBoneTransform) and of every node.
//
// Usage:
//   node three_vertices.mjs <node_modules> dump <file> [times.json] [--normalize-keys]
//     -> stdout JSON {"animations": [{"index", "name", "times", "nodes": {"<node>": [[x,y,z] per time]},
//                     "meshes": [{"key": "<node>/<mesh>/<primitive>", "name", "skinned", "count",
//                                 "positions": [[x,y,z, x,y,z, ...] per time]}]}]}
//   node three_vertices.mjs <node_modules> compare <original> <other> [times.json] [--normalize-keys]
//     -> stdout JSON {"animations": [{"index", "name", "samples", "vertex": {"max_m", "mesh", "vertex", "time"},
//                     "node": {"max_m", "node", "name", "time"}, "joint": {... over skin joints only}}],
//                     "vertex_max_m", "node_max_m", "joint_max_m"}
//       (distances in the file's units, which glTF defines as metres)
// times.json: {"<animation index>": [t0, t1, ...]} in seconds. Without it: every key time of each animation of
// the (first) file and the midpoints between consecutive key times.
// --normalize-keys: normalize LINEAR/STEP rotation keys after loading (three.js plays dequantized keys as they
// are; see three_playback.mjs). Textures are not decoded (no DOM in node).
import fs from 'node:fs';
import { loadScene, loadThree, play } from './three_scene.mjs';

const normalizeKeys = process.argv.includes('--normalize-keys');
const args = process.argv.slice(2).filter((a) => a !== '--normalize-keys');
const [nodeModules, mode, ...rest] = args;
const usage = 'usage: three_vertices.mjs <node_modules> dump <file> [times.json] | compare <a> <b> [times.json]';
if (!nodeModules || !['dump', 'compare'].includes(mode)) {
  console.error(usage);
  process.exit(2);
}
const three = await loadThree(nodeModules);
const { THREE } = three;

// loadScene's scene, with its mesh primitives ({key: "<node>/<mesh>/<primitive>", obj}) and skin joint nodes.
async function load(file) {
  const scene = await loadScene(three, file, { normalizeKeys });
  const { gltf, root, nodes } = scene;
  const meshes = [];
  const joints = new Set();
  root.traverse((obj) => {
    if (obj.isSkinnedMesh) for (const bone of obj.skeleton.bones) joints.add(bone);
  });
  root.traverse((obj) => {
    if (!(obj.isMesh || obj.isPoints || obj.isLine)) return;
    const assoc = gltf.parser.associations.get(obj);
    if (!assoc || assoc.primitives === undefined) return;
    let owner = obj;
    while (owner && (gltf.parser.associations.get(owner) || {}).nodes === undefined) owner = owner.parent;
    const node = owner ? gltf.parser.associations.get(owner).nodes : -1;
    meshes.push({ key: `${node}/${assoc.meshes}/${assoc.primitives}`, obj });
  });
  const jointNodes = new Set([...nodes].filter(([, o]) => joints.has(o)).map(([i]) => i));
  return { ...scene, meshes, jointNodes };
}

function defaultTimes(gltf) {
  const out = {};
  gltf.animations.forEach((clip, i) => {
    const keys = [...new Set(clip.tracks.flatMap((t) => [...t.times]))].sort((a, b) => a - b);
    const mids = keys.slice(1).map((t, k) => (t + keys[k]) / 2);
    out[i] = [...keys, ...mids].sort((a, b) => a - b);
  });
  return out;
}

const v = new THREE.Vector3();
function vertices(obj) {
  const count = obj.geometry.attributes.position.count;
  const out = new Float64Array(count * 3);
  for (let i = 0; i < count; i++) {
    obj.getVertexPosition(i, v); // morphs, then (SkinnedMesh) applyBoneTransform: the mesh's local frame
    v.applyMatrix4(obj.matrixWorld);
    out[3 * i] = v.x; out[3 * i + 1] = v.y; out[3 * i + 2] = v.z;
  }
  return out;
}

function nodePositions(scene) {
  const out = new Map();
  for (const [i, obj] of scene.nodes) { obj.getWorldPosition(v); out.set(i, [v.x, v.y, v.z]); }
  return out;
}

const file = rest[0];
const a = await load(file);
if (mode === 'dump') {
  const request = rest[1] ? JSON.parse(fs.readFileSync(rest[1], 'utf8')) : defaultTimes(a.gltf);
  const animations = [];
  for (const [key, times] of Object.entries(request)) {
    const index = Number(key);
    const nodes = {};
    for (const i of a.nodes.keys()) nodes[i] = [];
    const meshes = a.meshes.map(({ key: k, obj }) => ({
      key: k, name: obj.name, skinned: !!obj.isSkinnedMesh, count: obj.geometry.attributes.position.count, positions: [],
    }));
    play(THREE, a, index, times, () => {
      for (const [i, p] of nodePositions(a)) nodes[i].push(p);
      a.meshes.forEach(({ obj }, m) => meshes[m].positions.push(Array.from(vertices(obj))));
    });
    animations.push({ index, name: a.gltf.animations[index].name, times, nodes, meshes });
  }
  process.stdout.write(JSON.stringify({ animations }));
} else {
  const b = await load(rest[1]);
  const request = rest[2] ? JSON.parse(fs.readFileSync(rest[2], 'utf8')) : defaultTimes(a.gltf);
  const bMeshes = new Map(b.meshes.map((m) => [m.key, m.obj]));
  const missing = a.meshes.filter((m) => !bMeshes.has(m.key)).map((m) => m.key);
  if (missing.length) { console.error(`meshes missing from ${rest[1]}: ${missing.join(', ')}`); process.exit(1); }
  const animations = [];
  let vertexMax = 0, nodeMax = 0, jointMax = 0;
  for (const [key, times] of Object.entries(request)) {
    const index = Number(key);
    if (!b.gltf.animations[index]) { console.error(`${rest[1]} has no animation ${index}`); process.exit(1); }
    // play the original, keep its positions, then the other file at the same times
    const ref = [];
    play(THREE, a, index, times, () => ref.push({ nodes: nodePositions(a), meshes: a.meshes.map(({ obj }) => vertices(obj)) }));
    const vertex = { max_m: 0, mesh: null, vertex: null, time: null };
    const node = { max_m: 0, node: null, name: null, time: null };
    const joint = { max_m: 0, node: null, name: null, time: null };
    play(THREE, b, index, times, (k) => {
      a.meshes.forEach(({ key: mk, obj }, m) => {
        const pa = ref[k].meshes[m];
        const pb = vertices(bMeshes.get(mk));
        for (let i = 0; i < pa.length; i += 3) {
          const d = Math.hypot(pa[i] - pb[i], pa[i + 1] - pb[i + 1], pa[i + 2] - pb[i + 2]);
          if (d > vertex.max_m) Object.assign(vertex, { max_m: d, mesh: `${mk} ${obj.name}`, vertex: i / 3, time: times[k] });
        }
      });
      for (const [i, p] of nodePositions(b)) {
        const q = ref[k].nodes.get(i);
        if (!q) continue;
        const d = Math.hypot(p[0] - q[0], p[1] - q[1], p[2] - q[2]);
        const name = a.gltf.parser.json.nodes[i].name ?? `node${i}`;
        if (d > node.max_m) Object.assign(node, { max_m: d, node: i, name, time: times[k] });
        if (a.jointNodes.has(i) && d > joint.max_m) Object.assign(joint, { max_m: d, node: i, name, time: times[k] });
      }
    });
    vertexMax = Math.max(vertexMax, vertex.max_m);
    nodeMax = Math.max(nodeMax, node.max_m);
    jointMax = Math.max(jointMax, joint.max_m);
    animations.push({ index, name: a.gltf.animations[index].name, samples: times.length, vertex, node, joint });
  }
  process.stdout.write(JSON.stringify({ animations, vertex_max_m: vertexMax, node_max_m: nodeMax, joint_max_m: jointMax }));
}
