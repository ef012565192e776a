// A minimal stand-in for the parts of three.js that SplatBuffer's generator and the PLY parser call.
const f32 = new Float32Array(1), u32 = new Uint32Array(f32.buffer);
function toHalfFloat(v) {  // round to nearest even, as numpy's float16
  f32[0] = v; const x = u32[0]; const sign = (x >>> 16) & 0x8000; let e = ((x >>> 23) & 0xff) - 127 + 15; let m = x & 0x7fffff;
  if (((x >>> 23) & 0xff) === 0xff) return sign | 0x7c00 | (m ? 0x200 : 0);
  if (e >= 31) return sign | 0x7c00;
  if (e <= 0) { if (e < -10) return sign; m |= 0x800000; const shift = 14 - e; let h = m >>> shift; const rem = m & ((1 << shift) - 1), half = 1 << (shift - 1);
    if (rem > half || (rem === half && (h & 1))) h++; return sign | h; }
  let h = (e << 10) | (m >>> 13); const rem = m & 0x1fff;
  if (rem > 0x1000 || (rem === 0x1000 && (h & 1))) h++;
  return sign | h;
}
function fromHalfFloat(h) { const s = h & 0x8000 ? -1 : 1, e = (h >> 10) & 0x1f, m = h & 0x3ff;
  if (e === 0) return s * m * 2 ** -24; if (e === 31) return m ? NaN : s * Infinity; return s * (1 + m / 1024) * 2 ** (e - 15); }
export const DataUtils = { toHalfFloat, fromHalfFloat };
export class Vector3 { constructor(x = 0, y = 0, z = 0) { this.x = x; this.y = y; this.z = z; }
  set(x, y, z) { this.x = x; this.y = y; this.z = z; return this; } copy(v) { this.x = v.x; this.y = v.y; this.z = v.z; return this; }
  sub(v) { this.x -= v.x; this.y -= v.y; this.z -= v.z; return this; } fromArray(a) { this.x = +a[0]; this.y = +a[1]; this.z = +a[2]; return this; }
  toArray() { return [this.x, this.y, this.z]; } lengthSq() { return this.x * this.x + this.y * this.y + this.z * this.z; } }
export class Quaternion { constructor(x = 0, y = 0, z = 0, w = 1) { this.x = x; this.y = y; this.z = z; this.w = w; }
  set(x, y, z, w) { this.x = x; this.y = y; this.z = z; this.w = w; return this; }
  normalize() { let l = Math.hypot(this.x, this.y, this.z, this.w); if (l === 0) { this.x = this.y = this.z = 0; this.w = 1; } else { this.x /= l; this.y /= l; this.z /= l; this.w /= l; } return this; } }
export class Matrix4 {} export class Matrix3 {}
