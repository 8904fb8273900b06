// The teleoperation page's 3-D view: the simulation's own geometry (the scene the first
// frame carries: MuJoCo's geoms, z up, metres), the moving bodies posed every frame, a
// camera the mentor orbits (drag) and zooms (wheel), drop lines from the tool's foot and
// the ball to the floor (depth is what a flat view hides), and the goal height drawn.
import * as THREE from "three";
import { OrbitControls } from "/static/vendor/three/OrbitControls.js";

function geometry(g) {
  const s = g.size;
  let geo;
  if (g.shape === "box") geo = new THREE.BoxGeometry(2 * s[0], 2 * s[1], 2 * s[2]);
  else if (g.shape === "sphere") geo = new THREE.SphereGeometry(s[0], 24, 16);
  else if (g.shape === "ellipsoid") { geo = new THREE.SphereGeometry(1, 24, 16); geo.scale(s[0], s[1], s[2]); }
  else if (g.shape === "capsule") geo = new THREE.CapsuleGeometry(s[0], 2 * s[1], 6, 16).rotateX(Math.PI / 2);
  else if (g.shape === "cylinder") geo = new THREE.CylinderGeometry(s[0], s[0], 2 * s[1], 24).rotateX(Math.PI / 2);
  else if (g.shape === "plane") geo = new THREE.PlaneGeometry(2 * (s[0] || 1), 2 * (s[1] || 1));
  return geo;
}

// MuJoCo's quaternion is (w, x, y, z); three.js's (x, y, z, w)
const quat = q => new THREE.Quaternion(q[1], q[2], q[3], q[0]);

function dropLine(colour) {
  const geo = new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(), new THREE.Vector3()]);
  const line = new THREE.Line(geo, new THREE.LineDashedMaterial({ color: colour, dashSize: 0.008, gapSize: 0.005 }));
  const mark = new THREE.Mesh(new THREE.RingGeometry(0.004, 0.007, 24),
                              new THREE.MeshBasicMaterial({ color: colour, side: THREE.DoubleSide }));
  return { line, mark };
}

export class BottleView {
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setSize(canvas.width, canvas.height, false);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xf4f4f4);
    this.camera = new THREE.PerspectiveCamera(40, canvas.width / canvas.height, 0.01, 10);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(0.45, -0.45, 0.38);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.target.set(0, 0, 0.12);
    this.controls.update();
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x888888, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.2);
    sun.position.set(0.3, -0.3, 0.8);
    this.scene.add(sun);
    this.bodies = {};
  }

  build(scene) {
    for (const g of scene.geoms) {
      const geo = geometry(g);
      if (!geo) continue;
      const [r, gr, b, a] = g.rgba;
      const mat = new THREE.MeshLambertMaterial({ color: new THREE.Color(r, gr, b), transparent: a < 1,
                                                  opacity: a, depthWrite: a >= 1 });
      const mesh = new THREE.Mesh(geo, mat);
      mesh.position.set(...g.pos);
      mesh.quaternion.copy(quat(g.quat));
      if (g.body === "world") this.scene.add(mesh);
      else {
        if (!this.bodies[g.body]) { this.bodies[g.body] = new THREE.Group(); this.scene.add(this.bodies[g.body]); }
        this.bodies[g.body].add(mesh);
      }
    }
    if (scene.goal) {  // the ball must rise above this height
      const z = scene.goal.ball_z[0];
      const ring = new THREE.Mesh(new THREE.RingGeometry(0.03, 0.075, 48),
                                  new THREE.MeshBasicMaterial({ color: 0x22aa22, transparent: true, opacity: 0.35,
                                                                side: THREE.DoubleSide, depthWrite: false }));
      ring.position.z = z;
      this.scene.add(ring);
    }
    this.drops = { foot: dropLine(0xcc4433), ball: dropLine(0x22aa22) };
    for (const d of Object.values(this.drops)) this.scene.add(d.line, d.mark);
  }

  // the frame to draw next: the socket's handler only stores it, and the browser draws
  // at its own pace, so that rendering never holds the control loop up
  update(m) {
    if (!this.latest) requestAnimationFrame(() => { this.render(this.latest); this.latest = null; });
    this.latest = m;
  }

  render(m) {
    for (const [name, p] of Object.entries(m.poses || {})) {
      const b = this.bodies[name];
      if (b) { b.position.set(p[0], p[1], p[2]); b.quaternion.copy(quat(p.slice(3))); }
    }
    const F = 0.035;  // the foot's length: its tip is where the mentor scoops from
    const tip = m.corner.map((c, i) => c + F * m.foot[i]);
    for (const [key, at] of [["foot", tip], ["ball", m.ball]]) {
      const d = this.drops[key];
      d.line.geometry.setFromPoints([new THREE.Vector3(at[0], at[1], at[2]), new THREE.Vector3(at[0], at[1], 0.0005)]);
      d.line.computeLineDistances();
      d.mark.position.set(at[0], at[1], 0.0008);
    }
    this.renderer.render(this.scene, this.camera);
  }
}
