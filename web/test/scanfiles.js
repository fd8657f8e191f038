// PCD and PLY files of given points (x, y, z, intensity as f32), written by hand from the formats'
// specifications, for the tests that check the page reads them as the CLI does.

const ascii = (points) => {
  const rows = [];
  for (let i = 0; i < points.length; i += 4) rows.push(Array.from(points.subarray(i, i + 4), String).join(' '));
  return rows.join('\n') + '\n';
};
const raw = (points) => Buffer.from(points.buffer, points.byteOffset, points.byteLength);

/** A PCD file, `DATA binary` or `DATA ascii`, fields x y z intensity (F 4). */
export function pcd(points, data = 'binary') {
  const n = points.length / 4;
  const header = [
    '# .PCD v0.7 - Point Cloud Data file format', 'VERSION 0.7', 'FIELDS x y z intensity', 'SIZE 4 4 4 4',
    'TYPE F F F F', 'COUNT 1 1 1 1', `WIDTH ${n}`, 'HEIGHT 1', 'VIEWPOINT 0 0 0 1 0 0 0', `POINTS ${n}`, `DATA ${data}`,
  ].join('\n') + '\n';
  return Buffer.concat([Buffer.from(header), data === 'binary' ? raw(points) : Buffer.from(ascii(points))]);
}

/** A PLY file, binary_little_endian or ascii, vertex properties float x y z intensity. */
export function ply(points, format = 'binary_little_endian') {
  const header = [
    'ply', `format ${format} 1.0`, 'comment written by fidnet-web tests', `element vertex ${points.length / 4}`,
    'property float x', 'property float y', 'property float z', 'property float intensity', 'end_header',
  ].join('\n') + '\n';
  return Buffer.concat([Buffer.from(header), format === 'ascii' ? Buffer.from(ascii(points)) : raw(points)]);
}
