// Load a .glb with three.js' GLTFLoader and print what it built: each InstancedMesh's name,
// instance count, instance matrices (column-major 4×4) and colours, material and normals.
//
// Usage: node tools/load-gltf-three.mjs THREE_BUNDLE FILE.glb
// THREE_BUNDLE is an ES module exporting THREE and GLTFLoader: NiceGUI's scene bundle
// (nicegui/elements/scene/dist/index.js), i.e. the three.js the studio's 3D view uses.

import { readFile } from "node:fs/promises";
import { pathToFileURL } from "node:url";

const [bundle, file] = process.argv.slice(2);
if (!bundle || !file) {
  console.error("usage: node tools/load-gltf-three.mjs THREE_BUNDLE FILE.glb");
  process.exit(2);
}
const { THREE, GLTFLoader } = await import(pathToFileURL(bundle).href);
const data = await readFile(file);
const gltf = await new GLTFLoader().parseAsync(data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength), "");
gltf.scene.updateMatrixWorld(true);
const meshes = [];
gltf.scene.traverse((o) => {
  if (!o.isInstancedMesh) return;
  const matrix = new THREE.Matrix4();
  const colour = new THREE.Color();
  const matrices = [];
  const colours = [];
  for (let i = 0; i < o.count; i++) {
    o.getMatrixAt(i, matrix);
    matrices.push(matrix.clone().premultiply(o.matrixWorld).elements);
    if (o.instanceColor) {
      o.getColorAt(i, colour);
      colours.push([colour.r, colour.g, colour.b]);
    }
  }
  meshes.push({
    name: o.name, count: o.count, matrices, colours: o.instanceColor ? colours : null,
    material: o.material.type, materialColour: o.material.color.toArray(),
    normals: Boolean(o.geometry.attributes.normal), triangles: o.geometry.index.count / 3,
  });
});
console.log(JSON.stringify({ revision: THREE.REVISION, meshes }));
