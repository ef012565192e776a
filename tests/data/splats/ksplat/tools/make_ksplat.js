// Writes a .ksplat with GaussianSplats3D's own PLY parser and SplatBuffer generator (see README.md).
import * as fs from 'fs';
import { INRIAV1PlyParser } from './src/loaders/ply/INRIAV1PlyParser.js';
import { SplatBufferGenerator } from './src/loaders/SplatBufferGenerator.js';
const [input, output, level, degree] = process.argv.slice(2);
const data = fs.readFileSync(input);
const array = INRIAV1PlyParser.parseToUncompressedSplatArray(data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength), parseInt(degree));
const generator = SplatBufferGenerator.getStandardGenerator(1, parseInt(level), 0, undefined, 100.0, 16);
const buffer = generator.generateFromUncompressedSplatArray(array);
fs.writeFileSync(output, Buffer.from(buffer.bufferData));
console.log(output, array.splatCount, buffer.getSplatCount());
