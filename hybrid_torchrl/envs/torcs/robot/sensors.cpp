// SCR sensors: track rangefinders against the track borders, and opponent sectors.
#include "sensors.h"

#include <math.h>

#include <algorithm>

#include <robottools.h>

namespace scr {

namespace {

const double kMaxPieceAngle = 2.0 * M_PI / 180.0;  // chord error < 0.02 % of the radius
const double kMaxPieceLength = 5.0;
const double kMaxStraightPiece = 25.0;

// Points of one border of a curve at angle offset t in [0, arc] from the segment start.
void curve_point(const tTrackSeg *seg, double radius, double t, double *x, double *y) {
    if (seg->type == TR_LFT) {
        double a = seg->angle[TR_ZS] + t;
        *x = seg->center.x + radius * sin(a);
        *y = seg->center.y - radius * cos(a);
    } else {
        double a = seg->angle[TR_ZS] - t;
        *x = seg->center.x - radius * sin(a);
        *y = seg->center.y + radius * cos(a);
    }
}

}  // namespace

void TrackSensors::init(tTrack *track) {
    pieces_.clear();
    length_ = track->length;
    tTrackSeg *first = track->seg->next;
    tTrackSeg *seg = first;
    for (int i = 0; i < track->nseg; ++i, seg = seg->next) {
        double s_start = seg->lgfromstart;
        if (seg->type == TR_STR) {
            // Short pieces keep the search window in cast() tight.
            int n = (int)ceil(seg->length / kMaxStraightPiece);
            if (n < 1) n = 1;
            for (int k = 0; k < n; ++k) {
                double a = (double)k / n, b = (double)(k + 1) / n;
                const t3Dd *v = seg->vertex;
                BorderPiece left = {v[TR_SL].x + a * (v[TR_EL].x - v[TR_SL].x),
                                    v[TR_SL].y + a * (v[TR_EL].y - v[TR_SL].y),
                                    v[TR_SL].x + b * (v[TR_EL].x - v[TR_SL].x),
                                    v[TR_SL].y + b * (v[TR_EL].y - v[TR_SL].y),
                                    s_start + a * seg->length, s_start + b * seg->length};
                BorderPiece right = {v[TR_SR].x + a * (v[TR_ER].x - v[TR_SR].x),
                                     v[TR_SR].y + a * (v[TR_ER].y - v[TR_SR].y),
                                     v[TR_SR].x + b * (v[TR_ER].x - v[TR_SR].x),
                                     v[TR_SR].y + b * (v[TR_ER].y - v[TR_SR].y),
                                     s_start + a * seg->length, s_start + b * seg->length};
                pieces_.push_back(left);
                pieces_.push_back(right);
            }
            continue;
        }
        double radii[2] = {seg->radiusl, seg->radiusr};
        for (int side = 0; side < 2; ++side) {
            double r = radii[side];
            int n = (int)ceil(seg->arc / kMaxPieceAngle);
            int n_len = (int)ceil(seg->arc * r / kMaxPieceLength);
            if (n_len > n) n = n_len;
            if (n < 1) n = 1;
            double px, py;
            curve_point(seg, r, 0.0, &px, &py);
            for (int k = 1; k <= n; ++k) {
                double frac = (double)k / n;
                double qx, qy;
                curve_point(seg, r, seg->arc * frac, &qx, &qy);
                BorderPiece piece = {px, py, qx, qy, s_start + seg->length * (k - 1) / n,
                                     s_start + seg->length * frac};
                pieces_.push_back(piece);
                px = qx;
                py = qy;
            }
        }
    }
    std::sort(pieces_.begin(), pieces_.end(),
              [](const BorderPiece &a, const BorderPiece &b) { return a.s0 < b.s0; });
    starts_.resize(pieces_.size());
    longest_ = 0.0;
    for (size_t i = 0; i < pieces_.size(); ++i) {
        starts_[i] = pieces_[i].s0;
        if (pieces_[i].s1 - pieces_[i].s0 > longest_) longest_ = pieces_[i].s1 - pieces_[i].s0;
    }
    // A ray of kTrackRange metres inside the track moves at most a few times that far along the
    // centre line (inner side of a hairpin); the window must not reach a bridge above the car.
    window_ = 3.0 * kTrackRange;
}

// Calls visit(piece) for the pieces overlapping [lo, hi] along the track, lo <= hi.
template <typename Visit>
void TrackSensors::for_range(double lo, double hi, Visit visit) const {
    // A piece overlapping lo starts at most longest_ before it.
    size_t i = std::lower_bound(starts_.begin(), starts_.end(), lo - longest_) - starts_.begin();
    for (; i < pieces_.size() && pieces_[i].s0 <= hi; ++i) {
        if (pieces_[i].s1 >= lo) visit(pieces_[i]);
    }
}

void TrackSensors::cast(double x, double y, double s, const double *headings, int n,
                        double *out) const {
    double dx[kTrackSensors + kFocusSensors];
    double dy[kTrackSensors + kFocusSensors];
    if (n > kTrackSensors + kFocusSensors) n = kTrackSensors + kFocusSensors;
    for (int i = 0; i < n; ++i) {
        dx[i] = cos(headings[i]);
        dy[i] = sin(headings[i]);
        out[i] = kTrackRange;
    }
    auto test = [&](const BorderPiece &p) {
        double ax = p.x0 - x, ay = p.y0 - y;
        double ex = p.x1 - p.x0, ey = p.y1 - p.y0;
        // Closest point of the piece to the car: no ray can hit the piece nearer than that.
        double ee = ex * ex + ey * ey;
        double u0 = ee > 0.0 ? -(ax * ex + ay * ey) / ee : 0.0;
        if (u0 < 0.0) u0 = 0.0;
        if (u0 > 1.0) u0 = 1.0;
        double cx = ax + u0 * ex, cy = ay + u0 * ey;
        double closest2 = cx * cx + cy * cy;
        if (closest2 > kTrackRange * kTrackRange) return;
        double a_cross_e = ax * ey - ay * ex;
        for (int i = 0; i < n; ++i) {
            if (closest2 >= out[i] * out[i]) continue;
            double denom = dx[i] * ey - dy[i] * ex;
            if (fabs(denom) < 1e-12) continue;
            double t = a_cross_e / denom;
            if (t < 0.0 || t >= out[i]) continue;
            double u = (ax * dy[i] - ay * dx[i]) / denom;
            if (u < 0.0 || u > 1.0) continue;
            out[i] = t;
        }
    };
    if (length_ < 2.0 * window_ + 1.0) {
        for (const BorderPiece &p : pieces_) test(p);
        return;
    }
    double pos = fmod(s, length_);
    if (pos < 0) pos += length_;
    double lo = pos - window_, hi = pos + window_;
    // The window may wrap around the start line.
    if (lo < 0) {
        for_range(lo + length_, length_, test);
        for_range(0.0, hi, test);
    } else if (hi > length_) {
        for_range(lo, length_, test);
        for_range(0.0, hi - length_, test);
    } else {
        for_range(lo, hi, test);
    }
}

namespace {

// Where a ray from a point on the track leaves it, by small steps; kTrackRange if it does not.
double march(tTrackSeg *seg, double x, double y, double heading) {
    const double step = 0.05;
    double dx = cos(heading) * step, dy = sin(heading) * step;
    tTrkLocPos p;
    for (double t = step; t <= kTrackRange; t += step) {
        RtTrackGlobal2Local(seg, (tdble)(x + dx * t / step), (tdble)(y + dy * t / step), &p,
                            TR_LPOS_MAIN);
        seg = p.seg;
        if (fabs(p.toMiddle) > 0.5 * seg->width) return t - 0.5 * step;
    }
    return kTrackRange;
}

}  // namespace

void self_test(tTrack *track, const TrackSensors &sensors, int samples, int *rays,
               double *max_error, double *mean_error) {
    const double offsets[3] = {-0.3, 0.0, 0.3};      // heading relative to the track [rad]
    const double lateral[3] = {0.25, 0.5, 0.75};     // fraction of the width from the right
    double angles[kTrackSensors];
    for (int i = 0; i < kTrackSensors; ++i) angles[i] = -90.0 + 10.0 * i;
    *rays = 0;
    *max_error = 0.0;
    double sum = 0.0;
    tTrackSeg *seg = track->seg->next;
    for (int k = 0; k < samples; ++k) {
        double s = track->length * (k + 0.5) / samples;
        while (!(s >= seg->lgfromstart && s < seg->lgfromstart + seg->length)) seg = seg->next;
        tTrkLocPos pos;
        pos.seg = seg;
        pos.type = TR_LPOS_MAIN;
        double along = s - seg->lgfromstart;
        pos.toStart = (tdble)(seg->type == TR_STR ? along : along / seg->radius);
        for (int l = 0; l < 3; ++l) {
            pos.toRight = (tdble)(lateral[l] * seg->width);
            pos.toMiddle = (tdble)(0.5 * seg->width - pos.toRight);
            tdble x, y;
            RtTrackLocal2Global(&pos, &x, &y, TR_TORIGHT);
            double tangent = RtTrackSideTgAngleL(&pos);
            for (int o = 0; o < 3; ++o) {
                double headings[kTrackSensors], got[kTrackSensors];
                for (int i = 0; i < kTrackSensors; ++i) {
                    headings[i] = tangent + offsets[o] - angles[i] * M_PI / 180.0;
                }
                sensors.cast(x, y, s, headings, kTrackSensors, got);
                for (int i = 0; i < kTrackSensors; ++i) {
                    double error = fabs(got[i] - march(seg, x, y, headings[i]));
                    if (error > *max_error) *max_error = error;
                    sum += error;
                    ++*rays;
                }
            }
        }
    }
    *mean_error = *rays ? sum / *rays : 0.0;
}

void opponent_sensors(const tCarElt *car, const tSituation *s, double *out) {
    for (int i = 0; i < kOpponentSensors; ++i) out[i] = kOpponentRange;
    for (int i = 0; i < s->_ncars; ++i) {
        const tCarElt *other = s->cars[i];
        if (other == car || (other->_state & RM_CAR_STATE_NO_SIMU)) continue;
        double dx = other->_pos_X - car->_pos_X;
        double dy = other->_pos_Y - car->_pos_Y;
        double dist = sqrt(dx * dx + dy * dy);
        if (dist >= kOpponentRange) continue;
        // SCR counts sectors clockwise; TORCS angles grow anticlockwise.
        double rel = atan2(dy, dx) - car->_yaw;
        rel = atan2(sin(rel), cos(rel));
        double clockwise_deg = -rel * 180.0 / M_PI;
        int sector = (int)floor((clockwise_deg + 180.0) / 10.0);
        if (sector < 0) sector = 0;
        if (sector >= kOpponentSensors) sector = kOpponentSensors - 1;
        if (dist < out[sector]) out[sector] = dist;
    }
}

}  // namespace scr
