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
globalThis.self = globalThis;
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';

const normalizeKeys = process.argv.includes('--normalize-keys');
const args = process.argv.slice(2).filter((a) => a !== '--normalize-keys');
const [nodeModules, mode, ...rest] = args;
const usage = 'usage: three_vertices.mjs <node_modules> dump <file> [times.json] | compare <a> <b> [times.json]';
if (!nodeModules || !['dump', 'compare'].includes(mode)) {
  console.error(usage);
  process.exit(2);
}
const nm = path.resolve(nodeModules);
const THREE = await import(pathToFileURL(path.join(nm, 'three', 'build', 'three.module.js')).href);
const { GLTFLoader } = await import(pathToFileURL(path.join(nm, 'three', 'examples', 'jsm', 'loaders', 'GLTFLoader.js')).href);
const { MeshoptDecoder } = await import(
  pathToFileURL(path.join(nm, 'three', 'examples', 'jsm', 'libs', 'meshopt_decoder.module.js')).href
);
await MeshoptDecoder.ready;

const nodeFetch = globalThis.fetch;
globalThis.fetch = async (request) => {
  const url = new URL(typeof request === 'string' ? request : request.url);
  if (url.protocol === 'data:') return nodeFetch(url.href);
  if (url.protocol !== 'file:') throw new Error(`refusing to fetch ${url.href}`);
  return new Response(fs.readFileSync(fileURLToPath(url)), { status: 200 });
};
globalThis.ProgressEvent ??= class ProgressEvent extends Event {
  constructor(type, init = {}) { super(type); Object.assign(this, init); }
};
class NoTextures {
  constructor(parser) { this.parser = parser; this.name = 'kfusd_no_textures'; }
  loadTexture() { return Promise.resolve(null); }
}

async function load(file) {
  const bytes = fs.readFileSync(file);
  const data = bytes.subarray(0, 4).toString('latin1') === 'glTF'
    ? bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength)
    : bytes.toString('utf8');
  const loader = new GLTFLoader();
  loader.setMeshoptDecoder(MeshoptDecoder);
  loader.register((parser) => new NoTextures(parser));
  const folder = pathToFileURL(path.dirname(path.resolve(file))).href + '/';
  const gltf = await new Promise((resolve, reject) => loader.parse(data, folder, resolve, reject));
  if (normalizeKeys) {
    for (const clip of gltf.animations) {
      for (const track of clip.tracks) {
        if (!(track instanceof THREE.QuaternionKeyframeTrack)) continue;
        if (track.createInterpolant.isInterpolantFactoryMethodGLTFCubicSpline) continue;
        const v = Float32Array.from(track.values);
        track.values = v;
        for (let k = 0; k < v.length; k += 4) {
          const n = Math.hypot(v[k], v[k + 1], v[k + 2], v[k + 3]);
          for (let c = 0; c < 4; c++) v[k + c] /= n;
        }
      }
    }
  }
  const root = new THREE.Group();
  for (const scene of gltf.scenes) root.add(scene);
  const nodes = new Map(); // node index -> Object3D
  const meshes = []; // {key, obj}
  const joints = new Set();
  root.traverse((obj) => {
    const assoc = gltf.parser.associations.get(obj);
    if (assoc && assoc.nodes !== undefined && !nodes.has(assoc.nodes)) nodes.set(assoc.nodes, obj);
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
  const restState = new Map();
  root.traverse((o) => restState.set(o, [o.position.clone(), o.quaternion.clone(), o.scale.clone(),
    o.morphTargetInfluences ? [...o.morphTargetInfluences] : null]));
  const jointNodes = new Set([...nodes].filter(([, o]) => joints.has(o)).map(([i]) => i));
  return { gltf, root, nodes, meshes, restState, jointNodes };
}

function restore(scene) {
  for (const [o, [p, q, s, w]] of scene.restState) {
    o.position.copy(p); o.quaternion.copy(q); o.scale.copy(s);
    if (w) o.morphTargetInfluences.splice(0, w.length, ...w);
  }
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

// Play animation `index` of `scene` at each time; call visit(timeIndex) after the pose is applied.
function play(scene, index, times, visit) {
  const clip = scene.gltf.animations[index];
  const mixer = new THREE.AnimationMixer(scene.root);
  const action = mixer.clipAction(clip);
  action.setLoop(THREE.LoopOnce, 1);
  action.clampWhenFinished = true;
  action.play();
  times.forEach((t, k) => {
    action.reset();
    mixer.setTime(Math.min(t, clip.duration));
    scene.root.updateMatrixWorld(true);
    visit(k);
  });
  action.stop();
  mixer.uncacheRoot(scene.root);
  restore(scene);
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
    play(a, index, times, () => {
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
    play(a, index, times, () => ref.push({ nodes: nodePositions(a), meshes: a.meshes.map(({ obj }) => vertices(obj)) }));
    const vertex = { max_m: 0, mesh: null, vertex: null, time: null };
    const node = { max_m: 0, node: null, name: null, time: null };
    const joint = { max_m: 0, node: null, name: null, time: null };
    play(b, index, times, (k) => {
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
