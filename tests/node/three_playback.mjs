// Play a glTF's animations with three.js (GLTFLoader + AnimationMixer) and print node world positions as JSON.
// Usage: node tests/node/three_playback.mjs <node_modules dir> <file.glb|.gltf> <times.json> [--normalize-keys]
// --normalize-keys: normalize the rotation keys of LINEAR/STEP quaternion tracks after loading. three.js plays
// dequantized (normalized-integer) rotations without renormalizing them, so a BYTE key of length 1.004 scales
// everything below its node by 1.008; with this flag three.js plays the unit keys a spec reader decodes.
// times.json: {"<animation index>": [t0, t1, ...], ...} in seconds. Output (stdout, one JSON object):
// {"animations": [{"index": i, "name": ..., "times": [...], "positions": {"<node index>": [[x, y, z], ...]},
//                  "weights": {"<node index>": [[w0, w1, ...], ...]}}]}
// EXT_meshopt_compression files are decoded with three's MeshoptDecoder, as a web page does.
// Only nodes three.js places in a scene are reported. Textures are not decoded (no DOM in node).
globalThis.self = globalThis;
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';

const args = process.argv.slice(2).filter((a) => a !== '--normalize-keys');
const normalizeKeys = process.argv.includes('--normalize-keys');
const [nodeModules, file, timesFile] = args;
if (!nodeModules || !file || !timesFile) {
  console.error('usage: three_playback.mjs <node_modules dir> <file> <times.json>');
  process.exit(2);
}
const nm = path.resolve(nodeModules);
const THREE = await import(pathToFileURL(path.join(nm, 'three', 'build', 'three.module.js')).href);
const { GLTFLoader } = await import(pathToFileURL(path.join(nm, 'three', 'examples', 'jsm', 'loaders', 'GLTFLoader.js')).href);
// EXT_meshopt_compression is decoded as a web page decodes it (three's own MeshoptDecoder).
const { MeshoptDecoder } = await import(pathToFileURL(path.join(nm, 'three', 'examples', 'jsm', 'libs', 'meshopt_decoder.module.js')).href);
await MeshoptDecoder.ready;

// FileLoader fetches external .bin files: serve them from disk, relative to the asset.
const assetDir = path.dirname(path.resolve(file));
// data: URIs go to node's own fetch; nothing else is fetched.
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

// No DOM: skip textures rather than failing on image decoding.
class NoTextures {
  constructor(parser) { this.parser = parser; this.name = 'kfusd_no_textures'; }
  loadTexture() { return Promise.resolve(null); }
}

const bytes = fs.readFileSync(file);
const data = bytes.subarray(0, 4).toString('latin1') === 'glTF'
  ? bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength)
  : bytes.toString('utf8');
const loader = new GLTFLoader();
loader.setMeshoptDecoder(MeshoptDecoder);
loader.register((parser) => new NoTextures(parser));
const gltf = await new Promise((resolve, reject) => loader.parse(data, pathToFileURL(assetDir).href + '/', resolve, reject));

if (normalizeKeys) {
  for (const clip of gltf.animations) {
    for (const track of clip.tracks) {
      if (!(track instanceof THREE.QuaternionKeyframeTrack)) continue;
      if (track.createInterpolant.isInterpolantFactoryMethodGLTFCubicSpline) continue; // normalizes its result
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
root.traverse((obj) => {
  const assoc = gltf.parser.associations.get(obj);
  if (assoc && assoc.nodes !== undefined && !nodes.has(assoc.nodes)) nodes.set(assoc.nodes, obj);
});
const rest = new Map();
for (const [i, obj] of nodes) rest.set(i, [obj.position.clone(), obj.quaternion.clone(), obj.scale.clone()]);
const restWeights = new Map();
for (const [i, obj] of nodes) if (obj.morphTargetInfluences) restWeights.set(i, [...obj.morphTargetInfluences]);

const request = JSON.parse(fs.readFileSync(timesFile, 'utf8'));
const out = [];
const v = new THREE.Vector3();
for (const [key, times] of Object.entries(request)) {
  const index = Number(key);
  const clip = gltf.animations[index];
  const mixer = new THREE.AnimationMixer(root);
  const action = mixer.clipAction(clip);
  action.setLoop(THREE.LoopOnce, 1);
  action.clampWhenFinished = true;
  action.play();
  const positions = {}, weights = {};
  for (const i of nodes.keys()) positions[i] = [];
  for (const i of restWeights.keys()) weights[i] = [];
  for (const t of times) {
    // A finished LoopOnce action stays paused and setTime() would leave it at 0: restart it for every sample.
    // Past the end every track holds its last key, as at the clip's duration.
    action.reset();
    mixer.setTime(Math.min(t, clip.duration));
    root.updateMatrixWorld(true);
    for (const [i, obj] of nodes) {
      obj.getWorldPosition(v);
      positions[i].push([v.x, v.y, v.z]);
      if (weights[i]) weights[i].push([...obj.morphTargetInfluences]);
    }
  }
  out.push({ index, name: clip.name, times, positions, weights });
  action.stop();
  mixer.uncacheRoot(root);
  for (const [i, [p, q, s]] of rest) { const o = nodes.get(i); o.position.copy(p); o.quaternion.copy(q); o.scale.copy(s); }
  for (const [i, w] of restWeights) nodes.get(i).morphTargetInfluences.splice(0, w.length, ...w);
}
console.log(JSON.stringify({ animations: out }));
