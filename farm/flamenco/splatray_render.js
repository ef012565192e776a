// SPDX-License-Identifier: MIT
//
// Flamenco 3 job type "splatray-render": renders frame chunks of a .blend file with the Splatray render engine on
// Flamenco Workers, then makes a preview video of the frames with FFmpeg.
//
// Install: copy this file into the Flamenco Manager's scripts/ folder (beside flamenco-manager) and restart the
// Manager; Blender's Flamenco add-on then offers "Splatray Render" as a job type. Every Worker needs Blender 4.2
// or newer with the Splatray extension installed and enabled for the user the Worker runs as (the engine
// SPLATRAY must exist, or `-E SPLATRAY` fails the task), and the shared storage that Flamenco uses for the .blend
// files and the render output. docs/distributed.md says more.

const JOB_TYPE = {
    label: "Splatray Render",
    description: "Render frames with the Splatray engine (Gaussian splats and meshes), then a preview video",
    settings: [
        // Chosen by the artist:
        { key: "frames", type: "string", required: true,
          eval: "f'{C.scene.frame_start}-{C.scene.frame_end}'",
          evalInfo: { showLinkButton: true, description: "Scene frame range" },
          description: "Frames to render: '47', '1-30', '3, 5-10, 47-327'" },
        { key: "chunk_size", type: "int32", default: 1, propargs: { min: 1 },
          description: "Frames per task: each task starts Blender and opens the .blend file once" },
        { key: "render_output_root", type: "string", subtype: "dir_path", required: true, visible: "submission",
          description: "Folder (on the shared storage) that receives a folder per job" },
        { key: "render_output_path", type: "string", subtype: "file_path", editable: false,
          eval: "str(Path(abspath(settings.render_output_root), jobname, '######'))",
          description: "Where the frames are written; the #s become the frame number" },
        { key: "make_preview_video", type: "bool", default: true, visible: "submission",
          description: "Make an MP4 of the frames with FFmpeg once they are rendered" },

        // Evaluated from the scene at submission:
        { key: "blendfile", type: "string", required: true, visible: "web",
          description: "The .blend file to render" },
        { key: "format", type: "string", required: true, visible: "web",
          eval: "C.scene.render.image_settings.file_format" },
        { key: "image_file_extension", type: "string", required: true, visible: "hidden",
          eval: "C.scene.render.file_extension", description: "The extension Blender gives the frames" },
        { key: "fps", type: "float", visible: "hidden", eval: "C.scene.render.fps / C.scene.render.fps_base" },
        { key: "has_previews", type: "bool", required: false, visible: "hidden",
          eval: "C.scene.render.image_settings.use_preview",
          description: "Whether Blender writes JPEG previews beside formats FFmpeg cannot read" },
        { key: "scene", type: "string", required: true, visible: "web", eval: "C.scene.name",
          description: "The scene to render" },
    ],
};

// Blender's names for the formats FFmpeg cannot read: the preview video is then made from Blender's JPEG
// previews, or not at all.
const FFMPEG_UNREADABLE_FORMATS = new Set(["OPEN_EXR", "OPEN_EXR_MULTILAYER", "EXR", "MULTILAYER"]);

function compileJob(job) {
    const settings = job.settings;
    const chunkSize = settings.chunk_size === undefined ? 1 : settings.chunk_size;
    if (!Number.isInteger(chunkSize) || chunkSize < 1) {
        throw `chunk_size must be a whole number >= 1, not ${settings.chunk_size}`;
    }
    const renderOutput = settings.render_output_path;
    const renderDir = path.dirname(renderOutput);

    const renderTasks = splatrayRenderTasks(settings, chunkSize, renderOutput);
    for (const task of renderTasks) {
        job.addTask(task);
    }
    const videoTask = previewVideoTask(settings, renderDir);
    if (videoTask) {
        for (const task of renderTasks) {
            videoTask.addDependency(task);
        }
        job.addTask(videoTask);
    }
}

// One task per chunk of frames: `blender -b FILE -E SPLATRAY -o OUTPUT -F FORMAT -f FIRST..LAST`.
function splatrayRenderTasks(settings, chunkSize, renderOutput) {
    const tasks = [];
    for (const chunk of frameChunker(settings.frames, chunkSize)) {
        const task = author.Task(`render-${chunk}`, "blender");
        task.addCommand(author.Command("blender-render", {
            exe: "{blender}",
            exeArgs: "{blenderArgs}",  // Flamenco's variable: -b -y (background, Python scripts allowed)
            argsBefore: [],
            blendfile: settings.blendfile,
            args: [
                "--scene", settings.scene,
                "-E", "SPLATRAY",
                "-o", renderOutput,
                "-F", settings.format,
                "-f", chunk.replaceAll("-", ".."),  // Blender's range is 1..10, Flamenco's chunk 1-10
            ],
        }));
        tasks.push(task);
    }
    return tasks;
}

// The MP4 of the rendered frames, as Flamenco's Simple Blender Render makes it (null when it cannot be made).
function previewVideoTask(settings, renderDir) {
    if (settings.make_preview_video === false) {
        return null;
    }
    const unreadable = FFMPEG_UNREADABLE_FORMATS.has(settings.format);
    if (unreadable && !settings.has_previews) {
        print(`splatray-render: no preview video: FFmpeg cannot read ${settings.format} and the scene writes no previews`);
        return null;
    }
    const extension = unreadable ? ".jpg" : settings.image_file_extension;
    const stem = path.stem(settings.blendfile).replace(".flamenco", "");
    const task = author.Task("preview-video", "ffmpeg");
    task.addCommand(author.Command("frames-to-video", {
        exe: "ffmpeg",
        fps: settings.fps,
        inputGlob: path.join(renderDir, `*${extension}`),
        outputFile: path.join(renderDir, `${stem}-${settings.frames}.mp4`),
        args: ["-c:v", "h264", "-crf", "20", "-g", "18", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",
               "-pix_fmt", "yuv420p", "-r", settings.fps, "-y"],
    }));
    return task;
}
