// k-buffer method (3DGRT-style): each traversal keeps the k nearest hits beyond the last composited one.
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <limits>
#include <optional>
#include <vector>

#include "math/simd.h"
#include "render/methods.h"

namespace splatray {
namespace {

// The nearest hits of a pass.
//
// Embree meets hits in no useful order, so they are not kept sorted while it traverses: they are appended, and
// once k have arrived the k-th nearest becomes the pass's bound, so that Embree culls everything beyond it. Hits
// in front of the bound keep coming; when 2k are held, a selection keeps the k nearest and tightens the bound.
// That costs O(1) per hit, amortised, against a heap's O(log k) of unpredictable branches, and every hit held
// is in front of the bound, so a pass composites all of them (possibly more than k): none beyond is skipped.
//
// The far end also comes in once the transmittance through the hits found so far falls under transmittance_min
// at some hit: hits not found yet can only lower it further, so compositing stops at or before that hit and
// nothing beyond matters. That needs a front-to-back scan; a running product over every hit added (never above
// the product over the hits kept) says when a scan can find something, and once a cut is found it stands.
// As a function object, so that the sorts and selections inline it.

struct Precedes {
    bool operator()(const GaussianHit& a, const GaussianHit& b) const { return precedes(a, b); }
};

// Each hit's place in the order of peaks: the peaks before it, and the equal ones stored before it. Positive
// floats' bits order as integers, and 32-bit ones compare eight at a time under AVX2.
SPLATRAY_SIMD_CLONES void rank_peaks(const int32_t* peaks, uint32_t n, uint32_t* ranks) {
    for (uint32_t i = 0; i < n; ++i) {
        const int32_t peak = peaks[i];
        uint32_t rank = 0;
        for (uint32_t j = 0; j < n; ++j) rank += uint32_t(peaks[j] < peak) + uint32_t((peaks[j] == peak) & (j < i));
        ranks[i] = rank;
    }
}

void insertion_sort(std::vector<GaussianHit>::iterator begin, std::vector<GaussianHit>::iterator end) {
    for (auto i = begin; i != end; ++i) {
        const GaussianHit hit = *i;
        auto j = i;
        for (; j != begin && precedes(hit, *(j - 1)); --j) *j = *(j - 1);
        *j = hit;
    }
}

// The sorts' work space, one per thread (a k-buffer lives for one pass of one ray: its own would be allocated
// for every ray).
struct SortSpace {
    std::vector<int32_t> peaks;
    std::vector<uint32_t> ranks;
    std::vector<GaussianHit> sorted;

    static SortSpace& of_thread(size_t n) {
        thread_local SortSpace work;
        if (work.sorted.size() < n) {
            work.peaks.resize(n);
            work.ranks.resize(n);
            work.sorted.resize(n);
        }
        return work;
    }
};

// Sorts n hits (by precedes) through rank_peaks. Hits at one peak (rare: coincident Gaussians, or one Gaussian
// in several instances) are then put in their index and instance order.
void sort_by_rank(GaussianHit* hits, uint32_t n) {
    SortSpace& work = SortSpace::of_thread(n);
    for (uint32_t i = 0; i < n; ++i) std::memcpy(&work.peaks[i], &hits[i].t, sizeof(int32_t));
    rank_peaks(work.peaks.data(), n, work.ranks.data());
    for (uint32_t i = 0; i < n; ++i) work.sorted[work.ranks[i]] = hits[i];
    for (uint32_t i = 1; i < n; ++i)
        for (uint32_t j = i; j > 0 && work.sorted[j].t == work.sorted[j - 1].t &&
                             precedes(work.sorted[j], work.sorted[j - 1]); --j)
            std::swap(work.sorted[j], work.sorted[j - 1]);
    std::copy(work.sorted.begin(), work.sorted.begin() + n, hits);
}

class KBuffer final : public HitCollector {
public:
    KBuffer(int k, float transmittance_min) : k_(size_t(std::max(k, 1))), transmittance_min_(transmittance_min) {
        // The storage of an earlier ray of this thread: reserving 2k hits afresh for each ray cost a malloc and a
        // free per ray, which showed most where rays composite few Gaussians (the guitar's two or three).
        std::vector<std::vector<GaussianHit>>& pool = storage_pool();
        if (!pool.empty()) {
            hits_ = std::move(pool.back());
            pool.pop_back();
        }
        hits_.clear();
        hits_.reserve(2 * k_);
    }
    ~KBuffer() override { storage_pool().push_back(std::move(hits_)); }
    KBuffer(const KBuffer&) = delete;
    KBuffer& operator=(const KBuffer&) = delete;

    void begin_pass(float transmittance) {
        hits_.clear();
        start_transmittance_ = transmittance;
        running_transmittance_ = transmittance;
        cut_ = kNoCut;
        bounded_ = false;
        sorted_ = 0;
    }
    // Whether the bound pulled the far end in, so that hits beyond it are left for the next pass.
    bool bounded() const { return bounded_; }

    // The hits of the pass, nearest first (call once the traversal is over).
    const std::vector<GaussianHit>& sorted_hits() {
        sort_hits();
        return hits_;
    }

    float add(GaussianHit hit, float tfar) override {
        if (bounded_ && !precedes(hit, bound_)) return tfar;
        // Field by field: copied whole, GCC passes the hit through the stack as two 8-byte stores and one 16-byte
        // load, which stalls on store forwarding (3% of a seal render).
        GaussianHit& slot = hits_.emplace_back();
        slot.t = hit.t;
        slot.alpha = hit.alpha;
        slot.instance = hit.instance;
        slot.index = hit.index;
        if (!bounded_ && hits_.size() == k_) {
            bound_ = *std::max_element(hits_.begin(), hits_.end(), Precedes());
            bounded_ = true;
        } else if (hits_.size() == 2 * k_) {
            std::nth_element(hits_.begin(), hits_.begin() + std::ptrdiff_t(k_ - 1), hits_.end(), Precedes());
            hits_.resize(k_);
            sorted_ = 0;
            bound_ = hits_.back();
        }
        if (cut_ == kNoCut) {
            running_transmittance_ *= 1 - hit.alpha;
            if (running_transmittance_ < transmittance_min_) cut_ = find_cut();
        }
        if (cut_ != kNoCut) tfar = std::min(tfar, cut_);
        return bounded_ ? std::min(tfar, bound_.t) : tfar;
    }

private:
    static constexpr float kNoCut = std::numeric_limits<float>::infinity();

    // Hit storage that rays of this thread have returned (a stack: k-buffers may nest).
    static std::vector<std::vector<GaussianHit>>& storage_pool() {
        thread_local std::vector<std::vector<GaussianHit>> pool;
        return pool;
    }

    // The peak of the hit at which the transmittance through the hits kept falls under the minimum (dropping
    // the hits behind it), or kNoCut.
    float find_cut() {
        sort_hits();
        float transmittance = start_transmittance_, cut = kNoCut;
        for (size_t i = 0; i < hits_.size(); ++i) {
            transmittance *= 1 - hits_[i].alpha;
            if (transmittance < transmittance_min_) {
                hits_.resize(i + 1);
                sorted_ = hits_.size();
                cut = hits_[i].t;
                break;
            }
        }
        running_transmittance_ = transmittance;
        return cut;
    }

    // Sorts the hits, merging those of an earlier sort (a cut's scan) with the new ones. A pass's few dozen hits
    // arrive from Embree far from sorted (on the seal 26 new hits a sort, 17 places from their spot on average):
    // an insertion sort's shifts, or a quicksort's partitions, mispredict on every other compare (a fifth of a
    // seal render), where ranking them (sort_by_rank) is branch-free and vectorises. A handful of hits is
    // quicker to insert than to rank; beyond kRankSortMax (a pass of the default k = 256 holds up to 512) the
    // ranks' quadratic cost would take over.
    void sort_hits() {
        constexpr size_t kInsertionSortMax = 8, kRankSortMax = 128;
        const size_t n = hits_.size(), fresh = n - sorted_;
        if (fresh == 0) return;
        const auto tail = hits_.begin() + std::ptrdiff_t(sorted_);
        if (fresh > kRankSortMax)
            std::sort(tail, hits_.end(), Precedes());
        else if (fresh > kInsertionSortMax)
            sort_by_rank(&*tail, uint32_t(fresh));
        else
            insertion_sort(tail, hits_.end());
        if (sorted_ > 0) {
            SortSpace& work = SortSpace::of_thread(n);
            std::merge(hits_.begin(), tail, tail, hits_.end(), work.sorted.begin(), Precedes());
            std::copy(work.sorted.begin(), work.sorted.begin() + std::ptrdiff_t(n), hits_.begin());
        }
        sorted_ = n;
    }

    size_t k_;
    float transmittance_min_;
    float start_transmittance_ = 1;
    float running_transmittance_ = 1;
    float cut_ = kNoCut;
    bool bounded_ = false;
    GaussianHit bound_{};  // the k-th nearest hit held, once bounded
    std::vector<GaussianHit> hits_;  // all in front of the bound; the first sorted_ in order
    size_t sorted_ = 0;
};

// The forward render's sink: the compositor itself.
class CompositorSink final : public HitSink {
public:
    explicit CompositorSink(Compositor& compositor) : compositor_(compositor) {}
    bool composite(const GaussianHit& hit) override { return compositor_.add(hit); }
    float transmittance() const override { return compositor_.segment.transmittance; }

private:
    Compositor& compositor_;
};

}  // namespace

void traverse_kbuffer(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                      HitSink* const* sinks, SurfaceHit* surfaces, uint32_t* traversals, Horizon* horizon) {
    const GaussianResponse response{settings.alpha_min, settings.alpha_max};
    constexpr float kInfinity = std::numeric_limits<float>::infinity();
    struct Lane {
        Lane(const Ray& ray, const RenderSettings& settings)
            : buffer(settings.k, settings.transmittance_min), after(GaussianHit::all_up_to(ray.tnear)) {}
        KBuffer buffer;
        GaussianHit after;  // every hit up to this one is composited
        float far = 0;      // the far end of the lane's pass
        bool done = false;
    };
    std::optional<Lane> lanes[kPacketSize];
    for (int i = 0; i < count; ++i) {
        lanes[i].emplace(rays[i], settings);
        surfaces[i] = SurfaceHit{};
        traversals[i] = 0;
    }
    // The first pass stops at the guess; the packet's own ends make the next packet's guess.
    float first_far = horizon ? horizon->t : kInfinity;
    float packet_end = 0;

    // Each pass traces the rays that are not done yet together, each from its last composited hit on.
    for (;;) {
        int active[kPacketSize], n = 0;
        Ray pass[kPacketSize];
        GaussianHit after[kPacketSize];
        HitCollector* collectors[kPacketSize];
        for (int i = 0; i < count; ++i) {
            Lane& lane = *lanes[i];
            if (lane.done) continue;
            lane.buffer.begin_pass(sinks[i]->transmittance());
            lane.far = std::min(rays[i].tfar, std::max(first_far, lane.after.t));
            pass[n] = rays[i];
            pass[n].tnear = lane.after.t;
            pass[n].tfar = lane.far;
            after[n] = lane.after;
            collectors[n] = &lane.buffer;
            active[n++] = i;
        }
        if (n == 0) break;
        first_far = kInfinity;
        SurfaceHit found[kPacketSize];
        scene.bvh().intersect(n, pass, after, response, collectors, found);
        for (int j = 0; j < n; ++j) {
            const int i = active[j];
            Lane& lane = *lanes[i];
            ++traversals[i];
            for (const GaussianHit& hit : lane.buffer.sorted_hits()) {
                if (found[j].valid() && hit.t >= found[j].t) break;
                if (!sinks[i]->composite(hit)) {
                    lane.done = true;  // saturated: nothing behind is visible
                    packet_end = std::max(packet_end, hit.t);
                    break;
                }
                lane.after = hit;
            }
            if (lane.done) continue;
            if (found[j].valid()) {
                // A surface: the pass's far end was at or beyond it, so every hit in front of it was seen.
                surfaces[i] = found[j];
                lane.done = true;
                packet_end = std::max(packet_end, found[j].t);
            } else if (lane.buffer.bounded()) {
                continue;  // hits beyond the bound are left for the next pass
            } else if (lane.far == rays[i].tfar) {
                lane.done = true;  // every hit on the ray was seen: it leaves the scene
                packet_end = kInfinity;
            } else {
                // The pass stopped at the guess, every hit in front of it composited: go on from there.
                lane.after = GaussianHit::all_up_to(lane.far);
            }
        }
    }
    if (horizon) horizon->t = packet_end * Horizon::kMargin;
}

void trace_kbuffer(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                   GaussianSegment* segments, Horizon* horizon) {
    std::optional<Compositor> compositors[kPacketSize];
    std::optional<CompositorSink> sinks[kPacketSize];
    HitSink* sink_pointers[kPacketSize];
    for (int i = 0; i < count; ++i) {
        compositors[i].emplace(scene, rays[i], settings);
        sinks[i].emplace(*compositors[i]);
        sink_pointers[i] = &*sinks[i];
    }
    SurfaceHit surfaces[kPacketSize];
    uint32_t traversals[kPacketSize];
    traverse_kbuffer(scene, rays, count, settings, sink_pointers, surfaces, traversals, horizon);
    for (int i = 0; i < count; ++i) {
        segments[i] = compositors[i]->segment;
        segments[i].surface = surfaces[i];
        segments[i].traversals = traversals[i];
    }
}

}  // namespace splatray
