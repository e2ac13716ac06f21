// Play a glTF's animations with three.js (GLTFLoader + AnimationMixer) and print node world positions as JSON.
// Usage: node tests/node/three_playback.mjs <node_modules dir> <file.glb|.gltf> <times.json> [<file> <times.json> ...]
//        [--normalize-keys]
// Several files: one node start (three.js loaded once); each file is loaded into its own scene and played alone.
// --normalize-keys: normalize the rotation keys of LINEAR/STEP quaternion tracks after loading. three.js plays
// dequantized (normalized-integer) rotations without renormalizing them, so a BYTE key of length 1.004 scales
// everything below its node by 1.008; with this flag three.js plays the unit keys a spec reader decodes.
// times.json: {"<animation index>": [t0, t1, ...], ...} in seconds. Output (stdout, one JSON object per file, one
// line each, in the order given):
// {"animations": [{"index": i, "name": ..., "times": [...], "positions": {"<node index>": [[x, y, z], ...]},
//                  "weights": {"<node index>": [[w0, w1, ...], ...]}}]}
// EXT_meshopt_compression files are decoded with three's MeshoptDecoder, as a web page does (three_scene.mjs).
// Only nodes three.js places in a scene are reported. Textures are not decoded (no DOM in node).
import fs from 'node:fs';
import { loadScene, loadThree, play } from './three_scene.mjs';

const args = process.argv.slice(2).filter((a) => a !== '--normalize-keys');
const normalizeKeys = process.argv.includes('--normalize-keys');
const [nodeModules, ...pairs] = args;
if (!nodeModules || pairs.length === 0 || pairs.length % 2) {
  console.error('usage: three_playback.mjs <node_modules dir> <file> <times.json> [<file> <times.json> ...]');
  process.exit(2);
}
const three = await loadThree(nodeModules);
const { THREE } = three;

async function playFile(file, timesFile) {
  const scene = await loadScene(three, file, { normalizeKeys });
  const { gltf, nodes } = scene;
  const morphed = [...nodes].filter(([, obj]) => obj.morphTargetInfluences).map(([i]) => i);
  const request = JSON.parse(fs.readFileSync(timesFile, 'utf8'));
  const out = [];
  const v = new THREE.Vector3();
  for (const [key, times] of Object.entries(request)) {
    const index = Number(key);
    const positions = {}, weights = {};
    for (const i of nodes.keys()) positions[i] = [];
    for (const i of morphed) weights[i] = [];
    play(THREE, scene, index, times, () => {
      for (const [i, obj] of nodes) {
        obj.getWorldPosition(v);
        positions[i].push([v.x, v.y, v.z]);
        if (weights[i]) weights[i].push([...obj.morphTargetInfluences]);
      }
    });
    out.push({ index, name: gltf.animations[index].name, times, positions, weights });
  }
  return { animations: out };
}

for (let k = 0; k < pairs.length; k += 2) console.log(JSON.stringify(await playFile(pairs[k], pairs[k + 1])));
