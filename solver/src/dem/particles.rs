//! The particle set as struct-of-arrays: one `Vec` per quantity, indexed by
//! the particle's current slot (slots are reordered spatially; `id` is stable).

use nalgebra::Vector3;

/// Number of plane walls a particle can touch: left, right, bottom, back, front
/// (and the lid in closed boxes).
pub const WALLS: usize = 6;

/// The state of one particle as the contact loops see it during a step,
/// packed so that visiting a neighbour touches two cache lines, not five,
/// as three rows of four values (see [`ContactBody::rows`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[repr(C, align(32))]
pub struct ContactBody {
    /// Centre position x(t+dt), m.
    pub position: Vector3<f64>,
    /// Radius, m.
    pub radius: f64,
    /// Trial velocity: the explicit prediction v(t+½dt) + a(t)·dt/2 of
    /// v(t+dt) that the dissipative terms see, m/s.
    pub velocity: Vector3<f64>,
    /// Species index.
    pub species: u32,
    /// Fills the second row (always 0; not stored in checkpoints).
    #[serde(skip)]
    pad_species: u32,
    /// Trial angular velocity (prediction of ω(t+dt)), rad/s.
    pub angular_velocity: Vector3<f64>,
    /// |velocity|, m/s: how fast the body can close on another (the pair
    /// loop's look-ahead, [`crate::dem::contact::ContactModel::LOOK_AHEAD`]).
    /// The drift rewrites it only for a law that looks ahead (no other
    /// reads it); not stored in checkpoints.
    #[serde(skip)]
    pub speed: f64,
}

// `rows` reads the record as twelve f64: it must have exactly this layout.
const _: () = {
    use std::mem::{align_of, offset_of, size_of};
    assert!(size_of::<ContactBody>() == 96 && align_of::<ContactBody>() == 32);
    assert!(offset_of!(ContactBody, radius) == 24);
    assert!(offset_of!(ContactBody, velocity) == 32);
    assert!(offset_of!(ContactBody, species) == 56);
    assert!(offset_of!(ContactBody, pad_species) == 60);
    assert!(offset_of!(ContactBody, angular_velocity) == 64);
    assert!(offset_of!(ContactBody, speed) == 88);
};

impl ContactBody {
    /// The record as three aligned rows of four: `[x, y, z, r]` (m),
    /// `[v_x, v_y, v_z, ·]` (m/s; the last value holds the species' bits,
    /// not a number) and `[ω_x, ω_y, ω_z, |v|]` (rad/s, m/s), each one
    /// 32-byte load.
    #[inline(always)]
    pub fn rows(&self) -> &[[f64; 4]; 3] {
        // SAFETY: `ContactBody` is `repr(C)`, 96 bytes, aligned to 32 (more
        // than f64 needs), and its fields fill it without padding bytes (the
        // assertions above), so all 96 bytes are initialised; every bit
        // pattern is a valid f64.
        unsafe { &*(self as *const ContactBody).cast::<[[f64; 4]; 3]>() }
    }

    /// Sets the fields that do not change during a run: radius (m) and species.
    #[inline(always)]
    pub fn set_constants(&mut self, radius: f64, species: u8) {
        self.radius = radius;
        self.species = species as u32;
        self.pad_species = 0;
    }

    pub fn new(
        position: Vector3<f64>,
        radius: f64,
        velocity: Vector3<f64>,
        species: u8,
        angular_velocity: Vector3<f64>,
    ) -> ContactBody {
        ContactBody {
            position,
            radius,
            velocity,
            species: species as u32,
            pad_species: 0,
            angular_velocity,
            speed: velocity.norm(),
        }
    }
}

/// Struct-of-arrays particle state. SI units.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Particles {
    /// Stable particle id (the order of creation), −.
    pub id: Vec<u32>,
    /// Species index into `Scene::species`, −.
    pub species: Vec<u8>,
    /// Radius, m.
    pub radius: Vec<f64>,
    /// Mass, kg.
    pub mass: Vec<f64>,
    /// 1/mass, 1/kg.
    pub inv_mass: Vec<f64>,
    /// 1/moment of inertia, 1/(kg·m²).
    pub inv_inertia: Vec<f64>,
    /// Centre position, m.
    pub position: Vec<Vector3<f64>>,
    /// Velocity, m/s.
    pub velocity: Vec<Vector3<f64>>,
    /// Angular velocity, rad/s.
    pub angular_velocity: Vec<Vector3<f64>>,
    /// What the contact loops read of each particle, packed in one record
    /// (written by the drift; see [`ContactBody`]). Only the DEM step reads
    /// it, after its drift wrote it: between steps the moving fields may be
    /// those of an earlier step, as the one-sweep step writes its records
    /// to a ring of its own ([`crate::dem::sweep`]);
    /// [`Particles::refresh_contact_view`] brings them up to date.
    pub contact_view: Vec<ContactBody>,
    /// Total force of the last step (contacts + gravity + external), N.
    pub force: Vec<Vector3<f64>>,
    /// Total torque of the last step, N·m.
    pub torque: Vec<Vector3<f64>>,
    /// Force added by the gas coupling (drag, lift, pressure gradient), N.
    pub external_force: Vec<Vector3<f64>>,
    /// Force the walls exerted on the particle in the last step, N.
    pub wall_force: Vec<Vector3<f64>>,
    /// Tangential spring of each wall contact, m (`WALLS` per particle).
    pub wall_spring: Vec<[Vector3<f64>; WALLS]>,
    /// Bit w set while the particle touches wall w (so the springs of
    /// particles away from every wall are never touched in memory).
    pub wall_contacts: Vec<u8>,
}

impl Particles {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True if there are no particles.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Appends one particle at rest.
    pub fn push(&mut self, species: u8, radius: f64, mass: f64, inertia: f64, x: Vector3<f64>) {
        self.id.push(self.id.len() as u32);
        self.species.push(species);
        self.radius.push(radius);
        self.mass.push(mass);
        self.inv_mass.push(1.0 / mass);
        self.inv_inertia.push(1.0 / inertia);
        self.position.push(x);
        self.velocity.push(Vector3::zeros());
        self.angular_velocity.push(Vector3::zeros());
        self.contact_view.push(ContactBody::new(
            x,
            radius,
            Vector3::zeros(),
            species,
            Vector3::zeros(),
        ));
        self.force.push(Vector3::zeros());
        self.torque.push(Vector3::zeros());
        self.external_force.push(Vector3::zeros());
        self.wall_force.push(Vector3::zeros());
        self.wall_spring.push([Vector3::zeros(); WALLS]);
        self.wall_contacts.push(0);
    }

    /// Rewrites the contact view from the current state, with the current
    /// velocities as the trial velocities (start of a run, or after editing
    /// the particles by hand).
    pub fn refresh_contact_view(&mut self) {
        for i in 0..self.len() {
            self.contact_view[i] = ContactBody::new(
                self.position[i],
                self.radius[i],
                self.velocity[i],
                self.species[i],
                self.angular_velocity[i],
            );
        }
    }

    /// Gives back the spare capacity of every array (a state read from a
    /// checkpoint comes with up to twice the capacity it needs: the decoder
    /// grows each long array by doubling).
    pub fn shrink_to_fit(&mut self) {
        let Particles {
            id,
            species,
            radius,
            mass,
            inv_mass,
            inv_inertia,
            position,
            velocity,
            angular_velocity,
            contact_view,
            force,
            torque,
            external_force,
            wall_force,
            wall_spring,
            wall_contacts,
        } = self;
        id.shrink_to_fit();
        species.shrink_to_fit();
        radius.shrink_to_fit();
        mass.shrink_to_fit();
        inv_mass.shrink_to_fit();
        inv_inertia.shrink_to_fit();
        position.shrink_to_fit();
        velocity.shrink_to_fit();
        angular_velocity.shrink_to_fit();
        contact_view.shrink_to_fit();
        force.shrink_to_fit();
        torque.shrink_to_fit();
        external_force.shrink_to_fit();
        wall_force.shrink_to_fit();
        wall_spring.shrink_to_fit();
        wall_contacts.shrink_to_fit();
    }

    /// Reorders every array so that new slot `k` holds old slot `order[k]`.
    pub fn permute(&mut self, order: &[u32]) {
        fn apply<T: Copy + Send>(v: &mut Vec<T>, order: &[u32]) {
            let permuted: Vec<T> = order.iter().map(|&o| v[o as usize]).collect();
            *v = permuted;
        }
        // A bed at rest keeps its order: nothing to move.
        if order.iter().enumerate().all(|(k, &o)| o as usize == k) {
            return;
        }
        // The arrays are independent copies: two halves of about equal
        // bytes side by side (any thread count gives the same arrays).
        let Particles {
            id,
            species,
            radius,
            mass,
            inv_mass,
            inv_inertia,
            position,
            velocity,
            angular_velocity,
            contact_view,
            force,
            torque,
            external_force,
            wall_force,
            wall_spring,
            wall_contacts,
        } = self;
        rayon::join(
            || {
                apply(contact_view, order);
                apply(wall_spring, order);
                apply(id, order);
                apply(species, order);
                apply(wall_contacts, order);
            },
            || {
                apply(radius, order);
                apply(mass, order);
                apply(inv_mass, order);
                apply(inv_inertia, order);
                apply(position, order);
                apply(velocity, order);
                apply(angular_velocity, order);
                apply(force, order);
                apply(torque, order);
                apply(external_force, order);
                apply(wall_force, order);
            },
        );
    }

    /// Bytes held by the particle arrays (capacity, not length).
    pub fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        self.id.capacity() * size_of::<u32>()
            + self.species.capacity()
            + self.wall_contacts.capacity()
            + (self.radius.capacity()
                + self.mass.capacity()
                + self.inv_mass.capacity()
                + self.inv_inertia.capacity())
                * size_of::<f64>()
            + (self.position.capacity()
                + self.velocity.capacity()
                + self.angular_velocity.capacity()
                + self.force.capacity()
                + self.torque.capacity()
                + self.external_force.capacity()
                + self.wall_force.capacity())
                * size_of::<Vector3<f64>>()
            + self.wall_spring.capacity() * size_of::<[Vector3<f64>; WALLS]>()
            + self.contact_view.capacity() * size_of::<ContactBody>()
    }
}
