// Play two animations of a glTF at once with three.js r187 (GLTFLoader + MeshoptDecoder, AnimationMixer), as a
// page that layers or cross-fades clips does, and print every node's world position per time as JSON.
// Usage: node bench/qa_three_blend.mjs <node_modules> <file> <animA> <animB> <weightA> <weightB> <times.json>
// times.json: [t0, t1, ...] seconds (both actions at the same time). Output: {"<node>": [[x,y,z], ...]}.
globalThis.self = globalThis;
import fs from 'node:fs';
import path from 'node:path';
import { pathToFileURL } from 'node:url';

const [nodeModules, file, a, b, wa, wb, timesFile] = process.argv.slice(2);
const nm = path.resolve(nodeModules);
const THREE = await import(pathToFileURL(path.join(nm, 'three', 'build', 'three.module.js')).href);
const { GLTFLoader } = await import(pathToFileURL(path.join(nm, 'three', 'examples', 'jsm', 'loaders', 'GLTFLoader.js')).href);
const { MeshoptDecoder } = await import(pathToFileURL(path.join(nm, 'three', 'examples', 'jsm', 'libs', 'meshopt_decoder.module.js')).href);
await MeshoptDecoder.ready;
const bytes = fs.readFileSync(file);
const data = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
const loader = new GLTFLoader();
loader.setMeshoptDecoder(MeshoptDecoder);
const gltf = await new Promise((resolve, reject) => loader.parse(data, '', resolve, reject));
const root = new THREE.Group();
for (const scene of gltf.scenes) root.add(scene);
const nodes = new Map();
root.traverse((obj) => {
  const assoc = gltf.parser.associations.get(obj);
  if (assoc && assoc.nodes !== undefined && !nodes.has(assoc.nodes)) nodes.set(assoc.nodes, obj);
});
const mixer = new THREE.AnimationMixer(root);
const clipA = gltf.animations[Number(a)], clipB = gltf.animations[Number(b)];
const actA = mixer.clipAction(clipA), actB = mixer.clipAction(clipB);
for (const [act, w] of [[actA, Number(wa)], [actB, Number(wb)]]) {
  act.setLoop(THREE.LoopOnce, 1); act.clampWhenFinished = true; act.setEffectiveWeight(w); act.play();
}
const times = JSON.parse(fs.readFileSync(timesFile, 'utf8'));
const out = {};
for (const [i] of nodes) out[i] = [];
for (const t of times) {
  actA.time = Math.min(t, clipA.duration); actB.time = Math.min(t, clipB.duration);
  mixer.update(0);
  root.updateMatrixWorld(true);
  const v = new THREE.Vector3();
  for (const [i, obj] of nodes) { obj.getWorldPosition(v); out[i].push([v.x, v.y, v.z]); }
}
console.log(JSON.stringify(out));
