"""Stage 1, scene import: a capture (photos, a video, LLFF or transforms.json poses, Strecha
cameras, or a procedural layout) becomes a posed scene folder (scene.json + images)."""
