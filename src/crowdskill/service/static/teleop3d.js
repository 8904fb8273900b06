// The teleoperation page's 3-D view: the simulation's own geometry (the scene the first
// frame carries: MuJoCo's geoms, z up, metres), the moving bodies posed every frame, a
// camera the mentor orbits (drag) and zooms (wheel), drop lines from the tool's foot and
// the ball to the floor (depth is what a flat view hides), the goal height drawn, and the
// handle the tool is pulled to (an orange ball: drag it, or drag anywhere with Shift, to
// move it in the view's plane). In a headset (WebXR, where the browser offers one) the
// scene stands on a table before the mentor, and a controller, its trigger held, moves
// the handle as the hand moves.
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
    this.world = new THREE.Group();  // the simulation's frame (z up, metres)
    this.scene.add(this.world);
    this.bodies = {};
    this.pose = null;  // the handle's pose in the latest frame
  }

  // the scene of a new episode: whatever the last one built goes first
  build(scene) {
    this.world.clear();
    this.bodies = {};
    for (const g of scene.geoms) {
      const geo = geometry(g);
      if (!geo) continue;
      const [r, gr, b, a] = g.rgba;
      const mat = new THREE.MeshLambertMaterial({ color: new THREE.Color(r, gr, b), transparent: a < 1,
                                                  opacity: a, depthWrite: a >= 1 });
      const mesh = new THREE.Mesh(geo, mat);
      mesh.position.set(...g.pos);
      mesh.quaternion.copy(quat(g.quat));
      if (g.body === "world") this.world.add(mesh);
      else {
        if (!this.bodies[g.body]) { this.bodies[g.body] = new THREE.Group(); this.world.add(this.bodies[g.body]); }
        this.bodies[g.body].add(mesh);
      }
    }
    if (scene.goal) {  // the ball must rise above this height
      const z = scene.goal.ball_z[0];
      const ring = new THREE.Mesh(new THREE.RingGeometry(0.03, 0.075, 48),
                                  new THREE.MeshBasicMaterial({ color: 0x22aa22, transparent: true, opacity: 0.35,
                                                                side: THREE.DoubleSide, depthWrite: false }));
      ring.position.z = z;
      this.world.add(ring);
    }
    this.drops = { foot: dropLine(0xcc4433), ball: dropLine(0x22aa22) };
    for (const d of Object.values(this.drops)) this.world.add(d.line, d.mark);
    this.handle = new THREE.Mesh(new THREE.SphereGeometry(0.006, 16, 12),
                                 new THREE.MeshBasicMaterial({ color: 0xff9900, transparent: true, opacity: 0.85 }));
    this.spring = new THREE.Line(new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(), new THREE.Vector3()]),
                                 new THREE.LineBasicMaterial({ color: 0xff9900 }));
    this.world.add(this.handle, this.spring);
  }

  // a drag on the handle (or anywhere with Shift) moves it in the plane through it that
  // faces the camera, and onTarget gets each new pose; any other drag orbits the camera
  enableDrag(onTarget) {
    const ray = new THREE.Raycaster(), ndc = new THREE.Vector2(), plane = new THREE.Plane();
    const hit = new THREE.Vector3();
    let dragging = false;
    const aim = e => {
      const r = this.canvas.getBoundingClientRect();
      ndc.set(((e.clientX - r.left) / r.width) * 2 - 1, -((e.clientY - r.top) / r.height) * 2 + 1);
      ray.setFromCamera(ndc, this.camera);
    };
    // capture: ahead of the orbit controls' own listener on this canvas
    this.canvas.addEventListener("pointerdown", e => {
      if (!this.pose || !this.handle) return;
      aim(e);
      if (!e.shiftKey && ray.ray.distanceToPoint(this.handle.position) > 0.012) return;
      dragging = true;
      this.controls.enabled = false;
      this.canvas.setPointerCapture(e.pointerId);
      plane.setFromNormalAndCoplanarPoint(this.camera.getWorldDirection(new THREE.Vector3()),
                                          this.handle.position);
    }, { capture: true });
    this.canvas.addEventListener("pointermove", e => {
      if (!dragging) return;
      aim(e);
      if (ray.ray.intersectPlane(plane, hit)) onTarget([hit.x, hit.y, hit.z, ...this.pose.slice(3)]);
    });
    const end = () => { dragging = false; this.controls.enabled = true; };
    this.canvas.addEventListener("pointerup", end);
    this.canvas.addEventListener("pointercancel", end);
  }

  // whether this browser offers an immersive headset session (false where it has none)
  static async headset() {
    try { return Boolean(navigator.xr && await navigator.xr.isSessionSupported("immersive-vr")); }
    catch { return false; }
  }

  // a pose in the simulation's frame, of an object in the headset's space
  local(obj) {
    const m = this.world.matrixWorld.clone().invert().multiply(obj.matrixWorld);
    const p = new THREE.Vector3(), q = new THREE.Quaternion();
    m.decompose(p, q, new THREE.Vector3());
    return { p, q };
  }

  // the headset: the scene twice its size on a table before the mentor; while the
  // trigger is held the handle follows the controller's motion since it was pressed
  // (position and turn; the tool's angles are three.js's XYZ Euler angles)
  async enterHeadset(onTarget) {
    const session = await navigator.xr.requestSession("immersive-vr", { optionalFeatures: ["local-floor"] });
    this.world.rotation.x = -Math.PI / 2;
    this.world.scale.setScalar(2);
    this.world.position.set(0, 0.8, -0.5);
    this.world.updateMatrixWorld(true);
    this.renderer.xr.enabled = true;
    this.renderer.xr.setReferenceSpaceType("local-floor");
    await this.renderer.xr.setSession(session);
    const ctrl = this.renderer.xr.getController(0);
    this.scene.add(ctrl);
    let grip = null;
    ctrl.addEventListener("selectstart", () => { if (this.pose) grip = { at: this.local(ctrl), pose: this.pose.slice() }; });
    ctrl.addEventListener("selectend", () => { grip = null; });
    this.renderer.setAnimationLoop(() => {
      if (grip) {
        const now = this.local(ctrl);
        const p = now.p.clone().sub(grip.at.p).add(new THREE.Vector3(...grip.pose.slice(0, 3)));
        const turn = now.q.clone().multiply(grip.at.q.clone().invert());
        const q = turn.multiply(new THREE.Quaternion().setFromEuler(new THREE.Euler(...grip.pose.slice(3), "XYZ")));
        const a = new THREE.Euler().setFromQuaternion(q, "XYZ");
        onTarget([p.x, p.y, p.z, a.x, a.y, a.z]);
      }
      if (this.latest) { this.render(this.latest); this.latest = null; }
      else this.renderer.render(this.scene, this.camera);
    });
    session.addEventListener("end", () => {
      this.renderer.setAnimationLoop(null);
      this.latest = null;  // else update() would wait for a draw that no loop makes
      this.renderer.xr.enabled = false;
      this.world.rotation.x = 0; this.world.scale.setScalar(1); this.world.position.set(0, 0, 0);
    });
  }

  // the frame to draw next: the socket's handler only stores it, and the browser draws
  // at its own pace, so that rendering never holds the control loop up
  update(m) {
    if (m.handle) this.pose = m.handle;
    if (!this.latest && !this.renderer.xr.isPresenting)
      requestAnimationFrame(() => { this.render(this.latest); this.latest = null; });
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
    if (m.handle) {
      this.handle.position.set(m.handle[0], m.handle[1], m.handle[2]);
      this.spring.geometry.setFromPoints([this.handle.position, new THREE.Vector3(...m.corner)]);
    }
    this.renderer.render(this.scene, this.camera);
  }
}
