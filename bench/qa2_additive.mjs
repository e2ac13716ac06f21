// QA (session 7): three.js's additive-blending page (examples/webgl_animation_skinning_additive_blending.html, the
// Xbot example) on an input and on kfusd's output: the base clip plays at weight 1; every other clip named on the
// command line is made additive (AnimationUtils.makeClipAdditive, reference frame 0) and, where its name ends in
// "_pose", cut to frames 2..3 at 30 fps (AnimationUtils.subclip) as that page does, then played additively at
// weight 1. Prints the worst world-position distance of any node between the two files, metres.
//
// Usage: node bench/qa2_additive.mjs <node_modules> <input.glb> <output.glb> <base clip name> <additive clip name>...
//   -> stdout JSON {"max_m", "node", "time", "tracks": {"<clip>": [input tracks, output tracks]}}
import { loadScene, loadThree } from '../tests/node/three_scene.mjs';

const [nodeModules, input, output, baseName, ...additive] = process.argv.slice(2);
if (!nodeModules || !output || !baseName) {
  console.error('usage: qa2_additive.mjs <node_modules> <input> <output> <base> <additive>...');
  process.exit(2);
}
const three = await loadThree(nodeModules);
const { THREE } = three;

async function setUp(file) {
  const scene = await loadScene(three, file);
  const mixer = new THREE.AnimationMixer(scene.root);
  const byName = (n) => scene.gltf.animations.find((c) => c.name === n);
  const base = mixer.clipAction(byName(baseName));
  base.play();
  const tracks = {};
  for (const name of additive) {
    let clip = byName(name).clone();
    THREE.AnimationUtils.makeClipAdditive(clip);
    if (clip.name.endsWith('_pose')) clip = THREE.AnimationUtils.subclip(clip, clip.name, 2, 3, 30);
    tracks[name] = clip.tracks.length;
    const action = mixer.clipAction(clip);
    action.setEffectiveWeight(1);
    action.play();
  }
  return { scene, mixer, tracks, duration: byName(baseName).duration };
}

const a = await setUp(input);
const b = await setUp(output);
let worst = { max_m: 0, node: null, time: null };
const pa = new THREE.Vector3();
const pb = new THREE.Vector3();
const step = 1 / 60;
for (let k = 0; k * step <= a.duration; k++) {
  // both mixers advance by the same step, as a page's render loop does
  a.mixer.update(k === 0 ? 0 : step);
  b.mixer.update(k === 0 ? 0 : step);
  a.scene.root.updateMatrixWorld(true);
  b.scene.root.updateMatrixWorld(true);
  for (const [i, obj] of a.scene.nodes) {
    const other = b.scene.nodes.get(i);
    if (!other) continue;
    obj.getWorldPosition(pa);
    other.getWorldPosition(pb);
    const d = pa.distanceTo(pb);
    if (d > worst.max_m) worst = { max_m: d, node: obj.name, time: k * step };
  }
}
const tracks = {};
for (const name of additive) tracks[name] = [a.tracks[name], b.tracks[name]];
console.log(JSON.stringify({ ...worst, tracks }));
