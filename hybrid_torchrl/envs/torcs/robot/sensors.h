// Sensors of the SCR (Simulated Car Racing) championship, computed from TORCS's own state.
//
// The track rangefinders cast rays from the car against the borders of the main track. The
// borders are turned into line pieces once per race (straights: one piece, curves: one piece
// per few degrees) so that a tick costs a few thousand multiply-adds, not a march along each ray.
#ifndef HYBRIDSCR_SENSORS_H
#define HYBRIDSCR_SENSORS_H

#include <car.h>
#include <raceman.h>
#include <track.h>

#include <vector>

namespace scr {

const int kTrackSensors = 19;
const int kFocusSensors = 5;
const int kOpponentSensors = 36;
const double kTrackRange = 200.0;
const double kOpponentRange = 200.0;

// One straight piece of a track border, with where it lies along the track.
struct BorderPiece {
    double x0, y0, x1, y1;
    double s0, s1;  // distance from the start line at its two ends [m]
};

class TrackSensors {
  public:
    // Splits both borders of the main track into pieces; call once per race.
    void init(tTrack *track);

    // Distance [m] from (x, y) along each heading to the nearest border, at most kTrackRange.
    // s: the car's distance from the start line, used to look only at nearby pieces (so a
    // bridge over the track is never seen).
    void cast(double x, double y, double s, const double *headings, int n, double *out) const;

    double track_length() const { return length_; }

  private:
    template <typename Visit>
    void for_range(double lo, double hi, Visit visit) const;

    std::vector<BorderPiece> pieces_;  // sorted by s0
    std::vector<double> starts_;       // pieces_[i].s0, for binary search
    double longest_ = 0.0;             // longest piece along the track [m]
    double length_ = 0.0;
    double window_ = 600.0;
};

// Checks cast() against a 5 cm march along each ray that asks TORCS (RtTrackGlobal2Local)
// whether each point is still on the track, from `samples` places spread over the track.
// Fills the number of rays compared, their largest and mean absolute difference [m].
void self_test(tTrack *track, const TrackSensors &sensors, int samples, int *rays,
               double *max_error, double *mean_error);

// 36 sectors of 10 degrees around the car, clockwise from -180: distance of the nearest car.
void opponent_sensors(const tCarElt *car, const tSituation *s, double *out);

}  // namespace scr

#endif
