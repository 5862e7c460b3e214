// Makes the OpenNI `.oni` test recordings in fixtures/recordings/ with OpenNI2's own Recorder
// (the code that writes every OpenNI2 .oni), recording OpenNI2's built-in `Dummy` device, and
// dumps the frames exactly as the live streams delivered them beside each recording, so the
// tests of src/io/oni/ can compare what they decode with the truth pixel for pixel.
//
// Rerun (from the repository root; Debian's libopenni2-dev and libpng-dev):
//
//   g++ -O2 -std=c++17 -I/usr/include/openni2 pipeline/make_oni/make_oni.cpp -lOpenNI2 -lpng
//       -o /tmp/make_oni
//   /tmp/make_oni fixtures/recordings/openni2_dummy_jpeg 12 jpeg
//   /tmp/make_oni fixtures/recordings/openni2_dummy_rgb 2 raw
//
// `make_oni NAME FRAMES jpeg|raw` records the Dummy device's depth (DEPTH_1_MM 320x240, which
// the Recorder always writes with its 16zT codec) and colour (RGB888 320x240: JPEG when `jpeg`,
// the Recorder's lossy choice, else uncompressed) until each stream has delivered FRAMES frames,
// and writes:
//
//   NAME.oni              the recording
//   NAME.truth.csv        stream;index;frame_index;timestamp_us;recorded_us, one line a frame
//                         (index: the frame's row in the strip below; frame_index, timestamp_us:
//                         the live frame's own; recorded_us: the timestamp the Recorder writes,
//                         which counts from the stream's first recorded frame)
//   NAME.truth-depth.png  every depth frame, 16-bit grey, stacked top to bottom in order
//   NAME.truth-color.png  every colour frame, RGB, stacked the same way
//
// The Recorder is started before the streams, so every frame a stream delivers is recorded; a
// listener on each stream copies every frame too. The Recorder writes from a thread of its own,
// so after it is closed the program reads the .oni's record headers back and refuses (exit 1,
// nothing kept) if the frames it holds are not exactly the frames dumped. Debian's OpenNI2
// (2.2.0.33) leaves the file twice as long as what it wrote, zeros after the end record; those
// zeros are cut off (nothing else is touched; the reader ignores what follows the end record,
// and its unit tests check that). The Dummy device's
// frames and timestamps are synthetic (a ball over a table, 33 ms apart): a rerun gives the same
// pictures, though the number of frames each stream delivers before both reach FRAMES may vary.

#include <OpenNI.h>
#include <png.h>

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <unistd.h>

using namespace openni;

namespace {

struct Grabbed {
    int frame_index;
    uint64_t timestamp_us;
    int width, height;
    std::vector<uint8_t> data;
};

// Copies every frame its stream delivers.
class Grab : public VideoStream::NewFrameListener {
public:
    void onNewFrame(VideoStream& stream) override {
        VideoFrameRef f;
        if (stream.readFrame(&f) != STATUS_OK) {
            return;
        }
        const uint8_t* p = static_cast<const uint8_t*>(f.getData());
        std::lock_guard<std::mutex> lock(mutex);
        frames.push_back({f.getFrameIndex(), f.getTimestamp(), f.getWidth(), f.getHeight(),
                          std::vector<uint8_t>(p, p + f.getDataSize())});
    }
    size_t count() {
        std::lock_guard<std::mutex> lock(mutex);
        return frames.size();
    }
    std::mutex mutex;
    std::vector<Grabbed> frames;
};

bool fail(const std::string& what) {
    std::fprintf(stderr, "make_oni: %s (%s)\n", what.c_str(), OpenNI::getExtendedError());
    return false;
}

// The frames stacked top to bottom into one PNG: 16-bit grey (samples little-endian in `data`)
// or 8-bit RGB.
bool write_strip(const std::string& path, const std::vector<Grabbed>& frames, bool depth) {
    if (frames.empty()) {
        return false;
    }
    const int w = frames[0].width, h = frames[0].height;
    const size_t row = size_t(w) * (depth ? 2 : 3);
    FILE* f = std::fopen(path.c_str(), "wb");
    if (!f) {
        return false;
    }
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
    png_infop info = png_create_info_struct(png);
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_write_struct(&png, &info);
        std::fclose(f);
        return false;
    }
    png_init_io(png, f);
    png_set_IHDR(png, info, w, h * int(frames.size()), depth ? 16 : 8,
                 depth ? PNG_COLOR_TYPE_GRAY : PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
                 PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    png_set_compression_level(png, 9);
    png_write_info(png, info);
    std::vector<uint8_t> line(row);
    for (const Grabbed& g : frames) {
        if (g.width != w || g.height != h || g.data.size() < row * size_t(h)) {
            png_destroy_write_struct(&png, &info);
            std::fclose(f);
            return false;
        }
        for (int y = 0; y < h; ++y) {
            const uint8_t* src = g.data.data() + row * size_t(y);
            if (depth) {
                // PNG holds 16-bit samples big-endian.
                for (size_t i = 0; i + 1 < row; i += 2) {
                    line[i] = src[i + 1];
                    line[i + 1] = src[i];
                }
            } else {
                std::memcpy(line.data(), src, row);
            }
            png_write_row(png, line.data());
        }
    }
    png_write_end(png, nullptr);
    png_destroy_write_struct(&png, &info);
    return std::fclose(f) == 0;
}

uint32_t u32_at(const std::vector<uint8_t>& b, size_t at) {
    uint32_t v;
    std::memcpy(&v, b.data() + at, 4);
    return v;
}

uint64_t u64_at(const std::vector<uint8_t>& b, size_t at) {
    uint64_t v;
    std::memcpy(&v, b.data() + at, 8);
    return v;
}

// The timestamps of the frames the recording holds, per node id (the file's own layout: a
// 24-byte file header, then records of a 28-byte header and their fields and payload), and
// where its end record ends.
bool recorded_timestamps(const std::string& path, std::vector<uint64_t>* per_node, int nodes,
                         size_t* end, bool* zeros_after) {
    std::ifstream in(path, std::ios::binary);
    std::vector<uint8_t> b((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    size_t at = 24;
    while (at + 28 <= b.size()) {
        if (u32_at(b, at) != 0x0052494E) {
            return false;
        }
        const uint32_t type = u32_at(b, at + 4), node = u32_at(b, at + 8);
        const uint32_t fields = u32_at(b, at + 12), payload = u32_at(b, at + 16);
        if (type == 0x0A && node >= 1 && int(node) <= nodes && at + 40 <= b.size()) {
            per_node[node - 1].push_back(u64_at(b, at + 28));
        }
        if (type == 0x0B) {
            *end = at + 28;
            *zeros_after = true;
            for (size_t i = *end; i < b.size(); ++i) {
                *zeros_after = *zeros_after && b[i] == 0;
            }
            return true;
        }
        at += size_t(fields) + payload;
    }
    return false;
}

bool run(const std::string& name, size_t frames, bool jpeg) {
    if (OpenNI::initialize() != STATUS_OK) {
        return fail("cannot initialise OpenNI2");
    }
    Device device;
    if (device.open("Dummy") != STATUS_OK) {
        return fail("cannot open the Dummy device");
    }
    VideoStream depth, color;
    if (depth.create(device, SENSOR_DEPTH) != STATUS_OK ||
        color.create(device, SENSOR_COLOR) != STATUS_OK) {
        return fail("the Dummy device has no depth or no colour stream");
    }
    const std::string oni = name + ".oni";
    Recorder recorder;
    // Node ids follow the order of attachment: depth is node 1, colour node 2.
    if (recorder.create(oni.c_str()) != STATUS_OK || recorder.attach(depth, false) != STATUS_OK ||
        recorder.attach(color, jpeg) != STATUS_OK || recorder.start() != STATUS_OK) {
        return fail("cannot record " + oni);
    }
    // The Recorder starts on its own thread; give it time before the first frame arrives.
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    Grab grab_depth, grab_color;
    depth.addNewFrameListener(&grab_depth);
    color.addNewFrameListener(&grab_color);
    if (depth.start() != STATUS_OK || color.start() != STATUS_OK) {
        return fail("cannot start the streams");
    }
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    while ((grab_depth.count() < frames || grab_color.count() < frames) &&
           std::chrono::steady_clock::now() < deadline) {
        std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    depth.stop();
    color.stop();
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    depth.removeNewFrameListener(&grab_depth);
    color.removeNewFrameListener(&grab_color);
    recorder.stop();
    recorder.destroy();
    depth.destroy();
    color.destroy();
    device.close();
    OpenNI::shutdown();

    std::vector<uint64_t> recorded[2];
    size_t end = 0;
    bool zeros_after = false;
    if (!recorded_timestamps(oni, recorded, 2, &end, &zeros_after)) {
        std::fprintf(stderr, "make_oni: %s: cannot read its records back\n", oni.c_str());
        return false;
    }
    std::string csv = "stream;index;frame_index;timestamp_us;recorded_us\n";
    const char* names[2] = {"depth", "color"};
    std::vector<Grabbed>* grabbed[2] = {&grab_depth.frames, &grab_color.frames};
    for (int s = 0; s < 2; ++s) {
        const std::vector<Grabbed>& g = *grabbed[s];
        if (g.size() < frames || g.size() != recorded[s].size()) {
            std::fprintf(stderr, "make_oni: %s: %zu %s frames seen live, %zu recorded: rerun\n",
                         oni.c_str(), g.size(), names[s], recorded[s].size());
            return false;
        }
        for (size_t i = 0; i < g.size(); ++i) {
            // The Recorder's clock: the stream's first frame at 0, then the live intervals.
            const uint64_t want = g[i].timestamp_us - g[0].timestamp_us;
            if (recorded[s][i] != want ||
                (i > 0 && g[i].frame_index != g[i - 1].frame_index + 1)) {
                std::fprintf(stderr,
                             "make_oni: %s: %s frame %zu: live %d at %llu us, recorded at %llu "
                             "us: rerun\n",
                             oni.c_str(), names[s], i, g[i].frame_index,
                             (unsigned long long)g[i].timestamp_us,
                             (unsigned long long)recorded[s][i]);
                return false;
            }
            csv += std::string(names[s]) + ";" + std::to_string(i) + ";" +
                   std::to_string(g[i].frame_index) + ";" + std::to_string(g[i].timestamp_us) +
                   ";" + std::to_string(want) + "\n";
        }
    }
    if (zeros_after && truncate(oni.c_str(), off_t(end)) != 0) {
        std::fprintf(stderr, "make_oni: cannot cut %s to its end record\n", oni.c_str());
        return false;
    }
    std::ofstream(name + ".truth.csv") << csv;
    if (!write_strip(name + ".truth-depth.png", grab_depth.frames, true) ||
        !write_strip(name + ".truth-color.png", grab_color.frames, false)) {
        std::fprintf(stderr, "make_oni: cannot write the truth images of %s\n", name.c_str());
        return false;
    }
    std::printf("%s: %zu depth frames (16zT), %zu colour frames (%s)\n", oni.c_str(),
                grab_depth.frames.size(), grab_color.frames.size(), jpeg ? "JPEG" : "uncompressed");
    return true;
}

}  // namespace

int main(int argc, char** argv) {
    if (argc != 4 || std::atoi(argv[2]) < 1 ||
        (std::strcmp(argv[3], "jpeg") != 0 && std::strcmp(argv[3], "raw") != 0)) {
        std::fprintf(stderr, "usage: make_oni NAME FRAMES jpeg|raw\n");
        return 2;
    }
    const std::string name = argv[1];
    if (!run(name, size_t(std::atoi(argv[2])), std::strcmp(argv[3], "jpeg") == 0)) {
        for (const char* ext : {".oni", ".truth.csv", ".truth-depth.png", ".truth-color.png"}) {
            std::remove((name + ext).c_str());
        }
        return 1;
    }
    return 0;
}
