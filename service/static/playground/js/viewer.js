// The 3D view: the humanoid built once from GET /model/bodies (one group per body, its geoms inside in the
// body's frame), posed from each frame's body_pos and body_quat; the camera follows the root body.
import * as THREE from "three";
import { OrbitControls } from "../vendor/three/OrbitControls.js";

export const BACKGROUND = 0xeef1f4;
const FLOOR = 0xdde3ea;
// As the .rrd recordings: look at the body's centre from the front-left, a little above, ~2 body sizes away.
const VIEW_DIRECTION = new THREE.Vector3(1.0, 0.6, 0.35).normalize();
const VIEW_DISTANCE = 2.2; // body sizes (this camera's field of view is 45 degrees)
const MIN_BODY_SIZE = 1.0; // m

function color([r, g, b]) {
  return new THREE.Color().setRGB(r, g, b, THREE.SRGBColorSpace);
}

// A MuJoCo geom as a three.js mesh in its body's frame (null for kinds not drawn: the floor plane).
function mesh(geom) {
  const [a, b, c] = geom.size;
  let shape;
  if (geom.type === "sphere") shape = new THREE.SphereGeometry(a, 24, 16);
  else if (geom.type === "ellipsoid") shape = new THREE.SphereGeometry(1, 24, 16).scale(a, b, c);
  else if (geom.type === "capsule") shape = new THREE.CapsuleGeometry(a, 2 * b, 8, 16).rotateX(Math.PI / 2); // y -> z
  else if (geom.type === "cylinder") shape = new THREE.CylinderGeometry(a, a, 2 * b, 24).rotateX(Math.PI / 2);
  else if (geom.type === "box") shape = new THREE.BoxGeometry(2 * a, 2 * b, 2 * c);
  else return null;
  const out = new THREE.Mesh(shape, new THREE.MeshStandardMaterial({ color: color(geom.rgba), roughness: 0.75 }));
  out.position.fromArray(geom.pos);
  const [w, x, y, z] = geom.quat;
  out.quaternion.set(x, y, z, w);
  return out;
}

export class Viewer {
  constructor(container, bodies) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(window.devicePixelRatio);
    container.append(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.05, 500);
    this.camera.up.set(0, 0, 1);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8090a0, 2.0));
    const sun = new THREE.DirectionalLight(0xffffff, 1.5);
    sun.position.set(3, -2, 6);
    this.scene.add(sun);
    const floor = new THREE.Mesh(new THREE.PlaneGeometry(400, 400), new THREE.MeshStandardMaterial({ color: FLOOR }));
    floor.position.z = -0.001;
    const grid = new THREE.GridHelper(60, 60, 0x8a96a3, 0xaab4bf).rotateX(Math.PI / 2); // x-y plane, z up
    this.scene.add(floor, grid);
    this.groups = bodies.bodies.map(() => new THREE.Group());
    const index = new Map(bodies.bodies.map((body, i) => [body.name, i]));
    for (const geom of bodies.geoms) {
      const shape = geom.body === null ? null : mesh(geom);
      if (shape) this.groups[index.get(geom.body)].add(shape);
    }
    this.scene.add(...this.groups);
    this.root = index.get(bodies.root);
    this.followed = null; // the root's position when the camera last moved with it
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
    this.renderer.setAnimationLoop(() => {
      this.controls.update();
      this.renderer.render(this.scene, this.camera);
    });
  }

  resize() {
    const { clientWidth: width, clientHeight: height } = this.container;
    if (!width || !height) return;
    this.renderer.setSize(width, height);
    this.camera.aspect = width / height;
    this.camera.updateProjectionMatrix();
  }

  // Frame the body of `frame` afresh (a new run): its centre, from VIEW_DISTANCE body sizes away.
  frame(frame) {
    const box = new THREE.Box3().setFromPoints(frame.body_pos.map((p) => new THREE.Vector3(...p)));
    const centre = box.getCenter(new THREE.Vector3());
    const size = Math.max(...box.getSize(new THREE.Vector3()).toArray(), MIN_BODY_SIZE);
    this.controls.target.copy(centre);
    this.camera.position.copy(centre).addScaledVector(VIEW_DIRECTION, VIEW_DISTANCE * size);
    this.followed = new THREE.Vector3(...frame.body_pos[this.root]);
    this.show(frame);
  }

  // Pose every body; the camera and its target move with the root (the user's orbit is kept).
  show(frame) {
    frame.body_pos.forEach((p, i) => {
      this.groups[i].position.fromArray(p);
      const [w, x, y, z] = frame.body_quat[i];
      this.groups[i].quaternion.set(x, y, z, w);
    });
    const root = new THREE.Vector3(...frame.body_pos[this.root]);
    if (this.followed) {
      const delta = root.clone().sub(this.followed);
      this.camera.position.add(delta);
      this.controls.target.add(delta);
    }
    this.followed = root;
  }
}
