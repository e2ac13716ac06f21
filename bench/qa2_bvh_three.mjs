// QA (session 7): an independent reading of a BVH file against kfusd's glTF of it. three.js's BVHLoader parses
// the .bvh (its own channel-order and offset handling), an AnimationMixer plays it at every frame, and the world
// position of every joint (BVH file units x --unit metres) is compared with the same-named node of the glTF
// (GLTFLoader + MeshoptDecoder, tests/node/three_scene.mjs) at the same times.
//
// Usage: node bench/qa2_bvh_three.mjs <node_modules> <clip.bvh> <kfusd.glb> <metres per BVH unit>
//   -> stdout JSON {"frames", "joints_matched", "max_m", "joint", "time", "unmatched": [...]}
// End sites: BVHLoader names them "ENDSITE" bones; kfusd names them otherwise, so they are left out.
import fs from 'node:fs';
import path from 'node:path';
import { pathToFileURL } from 'node:url';
import { loadScene, loadThree } from '../tests/node/three_scene.mjs';

const [nodeModules, bvhFile, glbFile, unitText] = process.argv.slice(2);
if (!nodeModules || !bvhFile || !glbFile || !unitText) {
  console.error('usage: qa2_bvh_three.mjs <node_modules> <clip.bvh> <kfusd.glb> <metres per BVH unit>');
  process.exit(2);
}
const unit = Number(unitText);
const three = await loadThree(nodeModules);
const { THREE } = three;
const url = pathToFileURL(path.join(path.resolve(nodeModules), 'three', 'examples', 'jsm', 'loaders', 'BVHLoader.js'));
const { BVHLoader } = await import(url.href);
const bvh = new BVHLoader().parse(fs.readFileSync(bvhFile, 'utf8'));
const skel = bvh.skeleton;
const bvhRoot = new THREE.Group();
bvhRoot.add(skel.bones[0]);
const clip = bvh.clip;
const frameTime = clip.tracks[0].times[1] - clip.tracks[0].times[0];
const frames = clip.tracks[0].times.length;
const times = Array.from({ length: frames }, (_, k) => clip.tracks[0].times[k]);

const scene = await loadScene(three, glbFile);
const byName = new Map();
scene.root.traverse((o) => { if (o.name) byName.set(o.name, o); });
const glbClip = scene.gltf.animations[0];

const bones = skel.bones.filter((b) => b.name !== 'ENDSITE');
const matched = bones.filter((b) => byName.has(b.name) || byName.has(b.name.replace(/[^A-Za-z0-9_]/g, '_')));
const unmatched = bones.filter((b) => !matched.includes(b)).map((b) => b.name);
const other = (b) => byName.get(b.name) || byName.get(b.name.replace(/[^A-Za-z0-9_]/g, '_'));

const m1 = new THREE.AnimationMixer(bvhRoot);
const a1 = m1.clipAction(clip);
a1.setLoop(THREE.LoopOnce, 1);
a1.clampWhenFinished = true;
a1.play();
const m2 = new THREE.AnimationMixer(scene.root);
const a2 = m2.clipAction(glbClip);
a2.setLoop(THREE.LoopOnce, 1);
a2.clampWhenFinished = true;
a2.play();
let worst = { max_m: 0, joint: null, time: null };
const p1 = new THREE.Vector3();
const p2 = new THREE.Vector3();
for (const t of times) {
  a1.reset(); m1.setTime(t); bvhRoot.updateMatrixWorld(true);
  a2.reset(); m2.setTime(Math.min(t, glbClip.duration)); scene.root.updateMatrixWorld(true);
  for (const b of matched) {
    b.getWorldPosition(p1).multiplyScalar(unit);
    other(b).getWorldPosition(p2);
    const d = p1.distanceTo(p2);
    if (d > worst.max_m) worst = { max_m: d, joint: b.name, time: t };
  }
}
console.log(JSON.stringify({ frames, frame_time: frameTime, joints_matched: matched.length, ...worst, unmatched }));
