// Play two animations of a glTF at once with three.js r187 (GLTFLoader + MeshoptDecoder, AnimationMixer), as a
// page that layers or cross-fades clips does, and print every node's world position per time as JSON.
// Usage: node bench/qa_three_blend.mjs <node_modules> <file> <animA> <animB> <weightA> <weightB> <times.json>
// times.json: [t0, t1, ...] seconds (both actions at the same time). Output: {"<node>": [[x,y,z], ...]}.
import fs from 'node:fs';
import { loadScene, loadThree } from '../tests/node/three_scene.mjs';

const [nodeModules, file, a, b, wa, wb, timesFile] = process.argv.slice(2);
const three = await loadThree(nodeModules);
const { THREE } = three;
const { gltf, root, nodes } = await loadScene(three, file);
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
