// The part of three.js (web/vendor/three, 0.187.0) that the page uses, typed for tsc; three ships no
// declarations and @types/three would be a large dependency for a dozen names.
declare module 'three' {
  export class Vector3 {
    set(x: number, y: number, z: number): this;
  }
  export class Object3D {
    up: Vector3;
    position: Vector3;
    add(o: Object3D): this;
    remove(o: Object3D): this;
  }
  export class Scene extends Object3D {}
  export class Camera extends Object3D {}
  export class PerspectiveCamera extends Camera {
    constructor(fov: number, aspect: number, near: number, far: number);
  }
  export class WebGLRenderer {
    constructor(options: { canvas: HTMLCanvasElement; antialias?: boolean; preserveDrawingBuffer?: boolean });
    domElement: HTMLCanvasElement;
    render(scene: Object3D, camera: Camera): void;
  }
  export class BufferAttribute {
    constructor(array: Float32Array, itemSize: number);
  }
  export class BufferGeometry {
    setAttribute(name: string, attribute: BufferAttribute): this;
    dispose(): void;
  }
  export class PointsMaterial {
    constructor(options: { size?: number; vertexColors?: boolean });
  }
  export class Points extends Object3D {
    constructor(geometry: BufferGeometry, material: PointsMaterial);
    geometry: BufferGeometry;
  }
}
