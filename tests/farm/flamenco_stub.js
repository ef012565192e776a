// Runs a Flamenco job type's compileJob(job) under Node with a small stand-in for the globals Flamenco's
// Manager gives job types (author.Task / author.Command, path, print, frameChunker), and prints what was
// authored as JSON: {"tasks": [{name, type, dependencies, commands: [{type, parameters}]}], "log": [...]}.
//
// node flamenco_stub.js JOB_TYPE.js SETTINGS.json

"use strict";
const fs = require("fs");
const nodePath = require("path");
const vm = require("vm");

const [jobTypeFile, settingsFile] = process.argv.slice(2);
const log = [];

class Task {
    constructor(name, type) {
        this.name = name;
        this.type = type;
        this.commands = [];
        this.dependencies = [];
    }
    addCommand(command) { this.commands.push(command); }
    addDependency(task) { this.dependencies.push(task.name); }
}

// Flamenco's frameChunker: the frames of a range text ("1-10, 15") in chunks of `size`, each chunk written back
// as ranges ("1-3", "10,15").
function frameChunker(text, size) {
    const frames = [];
    for (const part of String(text).split(",").map(p => p.trim()).filter(p => p)) {
        const match = /^(-?\d+)(?:-(-?\d+))?$/.exec(part);
        if (!match) throw `invalid frame range '${part}'`;
        const first = Number(match[1]), last = match[2] === undefined ? first : Number(match[2]);
        for (let f = first; f <= last; f++) frames.push(f);
    }
    const chunks = [];
    for (let i = 0; i < frames.length; i += size) {
        const chunk = frames.slice(i, i + size), runs = [];
        let start = chunk[0];
        for (let j = 1; j <= chunk.length; j++) {
            if (j === chunk.length || chunk[j] !== chunk[j - 1] + 1) {
                runs.push(start === chunk[j - 1] ? `${start}` : `${start}-${chunk[j - 1]}`);
                start = chunk[j];
            }
        }
        chunks.push(runs.join(","));
    }
    return chunks;
}

const tasks = [];
const context = vm.createContext({
    author: {
        Task: (name, type) => new Task(name, type),
        Command: (type, parameters) => ({ type, parameters }),
    },
    path: {
        join: nodePath.posix.join, dirname: nodePath.posix.dirname, basename: nodePath.posix.basename,
        stem: p => nodePath.posix.basename(p, nodePath.posix.extname(p)),
    },
    print: (...parts) => log.push(parts.join(" ")),
    frameChunker,
});
vm.runInContext(fs.readFileSync(jobTypeFile, "utf8"), context, { filename: jobTypeFile });
const job = { settings: JSON.parse(fs.readFileSync(settingsFile, "utf8")), addTask: task => tasks.push(task) };
try {
    vm.runInContext("compileJob", context)(job);
} catch (error) {
    process.stdout.write(JSON.stringify({ error: String(error) }) + "\n");
    process.exit(3);
}
const jobType = vm.runInContext("JOB_TYPE", context);
process.stdout.write(JSON.stringify({ tasks, log, label: jobType.label, setting_keys: jobType.settings.map(s => s.key) }) + "\n");
