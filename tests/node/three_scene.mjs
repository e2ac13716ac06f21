// The three.js set-up the node scripts share (three_playback.mjs, three_vertices.mjs, meshopt_decode.mjs): three.js
// and its MeshoptDecoder from a node_modules folder, a GLTFLoader set up as a web page sets it up (MeshoptDecoder for
// EXT_meshopt_compression), a glTF loaded into one scene graph with its node index map, and playback of one
// animation at given times (AnimationMixer, LoopOnce, clamped) restoring the rest pose after.
//
// No DOM in node: textures are not decoded, external .bin files are read from disk relative to the asset and
// data: URIs go to node's own fetch; nothing else is fetched.
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';

function moduleUrl(nodeModules, ...parts) {
  return pathToFileURL(path.join(path.resolve(nodeModules), 'three', ...parts)).href;
}

// three's MeshoptDecoder (the decoder a web page uses), ready to decode.
export async function meshoptDecoder(nodeModules) {
  const { MeshoptDecoder } = await import(moduleUrl(nodeModules, 'examples', 'jsm', 'libs', 'meshopt_decoder.module.js'));
  await MeshoptDecoder.ready;
  return MeshoptDecoder;
}

// {THREE, GLTFLoader, MeshoptDecoder} from `nodeModules`, with the globals GLTFLoader needs in node.
export async function loadThree(nodeModules) {
  globalThis.self ??= globalThis;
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
  const THREE = await import(moduleUrl(nodeModules, 'build', 'three.module.js'));
  const { GLTFLoader } = await import(moduleUrl(nodeModules, 'examples', 'jsm', 'loaders', 'GLTFLoader.js'));
  return { THREE, GLTFLoader, MeshoptDecoder: await meshoptDecoder(nodeModules) };
}

// No DOM: skip textures rather than failing on image decoding.
class NoTextures {
  constructor(parser) { this.parser = parser; this.name = 'kfusd_no_textures'; }
  loadTexture() { return Promise.resolve(null); }
}

// Normalize the rotation keys of LINEAR/STEP quaternion tracks. three.js plays dequantized (normalized-integer)
// rotations without renormalizing them, so a BYTE key of length 1.004 scales everything below its node by 1.008;
// normalized, three.js plays the unit keys a spec reader decodes. CUBICSPLINE tracks normalize their result.
function normalizeRotationKeys(THREE, gltf) {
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

// Load a .glb or .gltf into one scene graph: {gltf, root (a Group holding every scene), nodes (node index ->
// Object3D, for nodes three.js places in a scene), restState}. `normalizeKeys`: see normalizeRotationKeys.
export async function loadScene(three, file, { normalizeKeys = false } = {}) {
  const { THREE, GLTFLoader, MeshoptDecoder } = three;
  const bytes = fs.readFileSync(file);
  const data = bytes.subarray(0, 4).toString('latin1') === 'glTF'
    ? bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength)
    : bytes.toString('utf8');
  const loader = new GLTFLoader();
  loader.setMeshoptDecoder(MeshoptDecoder);
  loader.register((parser) => new NoTextures(parser));
  const folder = pathToFileURL(path.dirname(path.resolve(file))).href + '/';
  const gltf = await new Promise((resolve, reject) => loader.parse(data, folder, resolve, reject));
  if (normalizeKeys) normalizeRotationKeys(THREE, gltf);
  const root = new THREE.Group();
  for (const scene of gltf.scenes) root.add(scene);
  const nodes = new Map();
  root.traverse((obj) => {
    const assoc = gltf.parser.associations.get(obj);
    if (assoc && assoc.nodes !== undefined && !nodes.has(assoc.nodes)) nodes.set(assoc.nodes, obj);
  });
  const restState = new Map();
  root.traverse((o) => restState.set(o, [o.position.clone(), o.quaternion.clone(), o.scale.clone(),
    o.morphTargetInfluences ? [...o.morphTargetInfluences] : null]));
  return { gltf, root, nodes, restState };
}

function restore(scene) {
  for (const [o, [p, q, s, w]] of scene.restState) {
    o.position.copy(p); o.quaternion.copy(q); o.scale.copy(s);
    if (w) o.morphTargetInfluences.splice(0, w.length, ...w);
  }
}

// Play animation `index` of `scene` (from loadScene) at each time (seconds); visit(timeIndex) is called once the
// pose is applied and the world matrices updated. The scene is back at rest after.
export function play(THREE, scene, index, times, visit) {
  const clip = scene.gltf.animations[index];
  const mixer = new THREE.AnimationMixer(scene.root);
  const action = mixer.clipAction(clip);
  action.setLoop(THREE.LoopOnce, 1);
  action.clampWhenFinished = true;
  action.play();
  times.forEach((t, k) => {
    // A finished LoopOnce action stays paused and setTime() would leave it at 0: restart it for every sample.
    // Past the end every track holds its last key, as at the clip's duration.
    action.reset();
    mixer.setTime(Math.min(t, clip.duration));
    scene.root.updateMatrixWorld(true);
    visit(k);
  });
  action.stop();
  mixer.uncacheRoot(scene.root);
  restore(scene);
}
